"""The scenario a bus command runs on: `--scenario` with `--port` and `--baud` applied."""

from __future__ import annotations

import argparse

from shunjun_drake.app.hil import with_port
from shunjun_drake.station.scenario import Scenario, load_scenario


def scenario_with_bus(args: argparse.Namespace) -> Scenario:
    """`args.scenario` loaded, its servo bus's port and baud rate replaced by `--port` and
    `--baud` when given (refused, naming the scenario's servos, unless they are IcsServos)."""
    scenario = load_scenario(args.scenario)
    if not (args.port or args.baud):
        return scenario
    return with_port(scenario, args.port, args.scenario, baudrate=args.baud)
