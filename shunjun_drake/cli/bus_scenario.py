"""The scenario a bus command runs on: `--scenario` with `--port` and `--baud` applied."""

from __future__ import annotations

import argparse
import dataclasses

from shunjun_drake.errors import ConfigError
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.station.scenario import Scenario, load_scenario, validate_scenario


def scenario_with_bus(args: argparse.Namespace) -> Scenario:
    """`args.scenario` loaded, its servo bus's port and baud rate replaced by `--port` and
    `--baud` when given (refused, naming the scenario's servos, unless they are IcsServos)."""
    scenario = load_scenario(args.scenario)
    changes = {k: v for k, v in (("port", args.port), ("baudrate", args.baud)) if v}
    if not changes:
        return scenario
    if not isinstance(scenario.servos, IcsServos):
        raise ConfigError(f"--port/--baud need a scenario with `servos: !IcsServos`; "
                          f"{args.scenario} uses {type(scenario.servos).__name__}")
    scenario = dataclasses.replace(scenario,
                                   servos=dataclasses.replace(scenario.servos, **changes))
    return validate_scenario(scenario, args.scenario)
