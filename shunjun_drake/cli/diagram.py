"""`shunjun diagram`: render the station's system diagram."""

import argparse

from shunjun_drake.resources import scenario_path
from shunjun_drake.station.diagram import render_diagram_svg
from shunjun_drake.station.scenario import load_scenario


def add_subparser(subparsers, name: str, help: str) -> None:
    p = subparsers.add_parser(name, help=help, description=(
        "Render the station's system diagram. Regenerates diagrams/<scenario>.svg "
        "(and the .dot source) from the scenario file."))
    p.add_argument("--scenario", default="sim",
                   help="scenario: a YAML path or a shipped name (default: sim)")
    p.add_argument("-o", "--output", default=None, help="SVG path (default: beside the scenario)")
    p.add_argument("--max-depth", type=int, default=1)
    p.set_defaults(func=_cli)


def _cli(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    out = args.output or str(scenario_path(args.scenario).with_suffix(".svg"))
    print(render_diagram_svg(scenario, out, args.max_depth))
    return 0
