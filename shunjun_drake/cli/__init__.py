"""The `shunjun` command line.

Subcommands live next to what they drive; each module offers
``add_subparser(subparsers)`` that registers its parser and sets
``func(args) -> int`` as the default, and types every value option with
``cli/options.py``. This file only collects them, checks the outputs (before
the command runs) and is the only place logging is configured.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from shunjun_drake.cli.options import Parser, check_outputs, mark_parsers
from shunjun_drake.errors import ShunjunError

# (subcommand, module, help). A module that is not present yet is skipped.
SUBCOMMANDS = [
    ("demo", "shunjun_drake.cli.demo", "simulate the robot: strike the opponent's targets"),
    ("run", "shunjun_drake.cli.run", "run the robot (real servos or the ICS emulator)"),
    ("servo", "shunjun_drake.cli.servo", "KONDO ICS servo tool: scan, ids, parameters, EEPROM, emulator"),
    ("calibrate", "shunjun_drake.cli.calibrate", "collect calibration samples and solve the calibration"),
    ("perceive", "shunjun_drake.cli.perceive", "detect targets in camera frames; record and view"),
    ("plan", "shunjun_drake.cli.plan", "plan a strike and show it"),
    ("diagram", "shunjun_drake.cli.diagram", "render the station's system diagram (SVG)"),
    ("replay", "shunjun_drake.cli.replay", "play a run log back through the diagram; is it reproduced?"),
    ("log", "shunjun_drake.cli.log", "run logs (MCAP): summary"),
    ("sweep", "shunjun_drake.cli.sweep", "Monte-Carlo bouts over opponents, placements and seeds"),
    ("teach", "shunjun_drake.cli.teach", "teach a motion by hand and play it back"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="shunjun",
        description="Shunjun: an autonomous robot-kendo arm on Drake.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module, help_text in SUBCOMMANDS:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            # Skip a subcommand whose module (or package) is not there; a
            # missing dependency *inside* it is a real error.
            if e.name and module.startswith(e.name):
                continue
            raise
        if hasattr(mod, "add_subparser"):
            mod.add_subparser(sub, name=name, help=help_text)
    mark_parsers(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit code (2: argparse refused the command line,
    1: a ShunjunError, which is printed as one line)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        check_outputs(args)  # a user's files are replaced only with --force
    except SystemExit as e:  # argparse's error (or --help) has been printed
        return e.code if isinstance(e.code, int) else 0 if e.code is None else 2
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    # Our own progress at INFO; other libraries (toppra's solver choice...) only when -v.
    logging.getLogger("shunjun_drake").setLevel(logging.DEBUG if args.verbose else logging.INFO)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ShunjunError as e:
        print(f"shunjun {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130

