"""The station's system diagram, rendered to SVG with Graphviz."""

import os
import subprocess
from pathlib import Path

from shunjun_drake.atomic import write_bytes, write_text
from shunjun_drake.errors import ModelFileError
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.scenario import Scenario


def render_diagram_svg(scenario: Scenario, path: str | os.PathLike, max_depth: int = 1) -> Path:
    """Write the station's system diagram as SVG (needs Graphviz `dot` or pydot)."""
    diagram = make_station(scenario)
    dot = diagram.GetGraphvizString(max_depth=max_depth)
    path = Path(path)
    try:
        svg = subprocess.run(["dot", "-Tsvg"], input=dot.encode(), capture_output=True,
                             check=True).stdout
    except FileNotFoundError:
        raise ModelFileError("Graphviz `dot` is not installed; install it (Debian: "
                             "`apt-get install graphviz`) to render the diagram") from None
    write_bytes(path, svg)
    write_text(path.with_suffix(".dot"), dot)
    return path


