"""`shunjun run`: the robot on the real servos or the ICS emulator; one JSON line."""

import argparse
import dataclasses
import json
import sys

from shunjun_drake.app.run import MOTIONS, run
from shunjun_drake.cli.log import add_log_options, run_log
from shunjun_drake.cli.options import BAUD, PORT, SCENARIO, Number, add_contact_speed
from shunjun_drake.errors import ConfigError
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.ics.protocol import BAUDRATES
from shunjun_drake.station.scenario import load_scenario, validate_scenario

#: The longest `--hold` [s]: an hour of holding the guard is a soak test, longer is a typo.
MAX_HOLD_S = 3600.0


def add_subparser(subparsers, name: str, help: str) -> None:
    p = subparsers.add_parser(name, help=help, description=(
        "Run the robot from a scenario: the real KONDO servos (the shipped `real`) or the "
        "ICS emulator (`shunjun servo emulate`, then --port PTY). Soft-starts into chudan, "
        "plays the motion in real time, ends with one JSON line. Exits 1 when the servos' fault "
        "policy latched a safe stop (the run ends there) or a servo was not answering at the "
        "end."))
    p.add_argument("--scenario", type=SCENARIO, default="real",
                   help="scenario: a YAML path or a shipped name (default: real)")
    p.add_argument("--port", type=PORT, default=None,
                   help="serial device or pyserial URL (overrides YAML)")
    p.add_argument("--baud", type=BAUD, default=None,
                   help=", ".join(map(str, BAUDRATES)) + " (overrides YAML)")
    p.add_argument("--motion", choices=MOTIONS, default="home",
                   help="home: hold the guard; men, kote, do, tsuki: that strike as the "
                        "planner plans it at the scenario's opponent placement")
    p.add_argument("--hold", type=Number(float, 0.0, MAX_HOLD_S), default=1.0,
                   help=f"seconds to hold for `home` (at most {MAX_HOLD_S:g})")
    add_contact_speed(p)
    add_log_options(p)
    p.set_defaults(func=_cli)


def _cli(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    if args.port or args.baud:
        if not isinstance(scenario.servos, IcsServos):
            raise ConfigError(f"--port/--baud need a scenario with `servos: !IcsServos`; "
                              f"{args.scenario} uses {type(scenario.servos).__name__}")
        changes = {"port": args.port} if args.port else {}
        if args.baud:
            changes["baudrate"] = args.baud
        scenario = dataclasses.replace(scenario,
                                       servos=dataclasses.replace(scenario.servos, **changes))
        validate_scenario(scenario, args.scenario)
    options = None
    if args.contact_speed is not None:
        # Deferred: the planner takes ~1.5 s to import, and only strikes need it.
        from shunjun_drake.planning.strike import PlannerOptions
        options = PlannerOptions(contact_speed_m_s=args.contact_speed)
    with run_log(args, "run"):
        figures = run(scenario, motion=args.motion, hold_s=args.hold, planner_options=options)
    print(json.dumps(figures))
    # The servo interface's fault policy judges the whole run (a safe stop is
    # latched): success is a run that played to its end with every servo answering.
    if figures["completed"] and figures["mode"] == "running":
        return 0
    print(f"shunjun run: the run ended {figures['mode']} at {figures['ended_at_s']} s: "
          f"{figures['last_error'] or 'a servo never answered'}", file=sys.stderr)
    return 1
