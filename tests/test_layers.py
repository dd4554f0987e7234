"""The package's imports point down: the contracts in pyproject.toml hold, and there is no cycle.

The contracts (import-linter, `[tool.importlinter]`) are the layers
cli > app > station > strategy > the parts > scene > the ground floor, and the
never-arrows: the bus, perception, calibration and planning never import the
station, the apps or the CLI; perception never imports the bus or the planner;
planning never imports the camera or the bus. The cycle check walks every
import, those inside functions too (grimp reads them all).
"""

import os
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

import shunjun_drake

PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph("shunjun_drake", cache_dir=None)


def test_the_graph_is_this_checkout(graph):
    # The graph is built from the package under test, with every module in it.
    package_dir = Path(shunjun_drake.__file__).parent
    files = {p for p in package_dir.rglob("*.py")}
    assert len(graph.modules) == len(files)
    assert "shunjun_drake.station.builder" in graph.modules


def test_import_contracts_hold():
    # In a child process: import-linter's CLI reconfigures logging (dictConfig disables
    # every logger that exists), which would silence the package's loggers for later tests.
    package_root = str(Path(shunjun_drake.__file__).resolve().parent.parent)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [package_root, *filter(None, [os.environ.get("PYTHONPATH")])]))
    run = subprocess.run(
        [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports; "
         f"sys.exit(lint_imports(config_filename={str(PYPROJECT)!r}, no_cache=True, "
         "no_logo=True))"], capture_output=True, text=True, env=env, timeout=300)
    code, report = run.returncode, run.stdout + run.stderr
    assert code == 0, report
    assert "0 broken" in report and "4 kept" in report, report


def _cycles(graph) -> list[list[str]]:
    cycles = set()
    for a in graph.modules:
        for b in graph.find_modules_directly_imported_by(a):
            if graph.chain_exists(importer=b, imported=a):
                chain = [a, *graph.find_shortest_chain(importer=b, imported=a)]
                i = chain.index(min(chain[:-1]))  # one rotation per cycle
                cycles.add(tuple(chain[i:-1] + chain[:i + 1]))
    return sorted(list(c) for c in cycles)


def test_no_import_cycles(graph):
    cycles = _cycles(graph)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_cycle_check_finds_a_cycle(graph):
    # A cycle added to a copy of the graph is found (the check is not vacuous).
    g = graph.copy() if hasattr(graph, "copy") else grimp.build_graph("shunjun_drake", cache_dir=None)
    g.add_import(importer="shunjun_drake.robot", imported="shunjun_drake.station.builder")
    assert any("shunjun_drake.robot" in c and "shunjun_drake.station.builder" in c
               for c in _cycles(g))
