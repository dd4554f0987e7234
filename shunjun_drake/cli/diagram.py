"""`shunjun diagram`: render the station's system diagram."""

import argparse
from pathlib import Path

from shunjun_drake.cli.options import SCENARIO, Number, OutputFile, add_force
from shunjun_drake.resources import scenario_path
from shunjun_drake.station.diagram import render_diagram_svg
from shunjun_drake.station.scenario import load_scenario


def add_subparser(subparsers, name: str, help: str) -> None:
    p = subparsers.add_parser(name, help=help, description=(
        "Render the station's system diagram as SVG (and its .dot source): beside a "
        "scenario file given by path (`diagrams/sim.yaml` in a checkout regenerates "
        "diagrams/sim.svg), in the working directory for a shipped name."))
    p.add_argument("--scenario", type=SCENARIO, default="sim",
                   help="scenario: a YAML path or a shipped name (default: sim)")
    p.add_argument("-o", "--output", default=None,
                   type=OutputFile(siblings=(".dot",),
                                   default=lambda args: str(default_output(args.scenario))),
                   help="SVG path, its .dot source beside it (default: beside the scenario "
                        "file, or ./NAME.svg)")
    p.add_argument("--max-depth", type=Number(int, 0), default=1,
                   help="levels of nested diagrams drawn (0: the station as one box)")
    add_force(p, "the SVG and .dot files")
    p.set_defaults(func=_cli)


def default_output(scenario: str) -> Path:
    """Beside a scenario file in the working directory; ./NAME.svg for a shipped scenario
    (never inside the installed package)."""
    given = Path(scenario)
    if given.is_file():
        return given.with_suffix(".svg")
    return Path(scenario_path(scenario).stem + ".svg")


def _cli(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    print(render_diagram_svg(scenario, args.output, args.max_depth))
    return 0
