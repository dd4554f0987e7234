"""Where the package's data lives: the models and the shipped scenarios.

`models/` and `diagrams/` sit at the top of the source tree and ship inside
the wheel as `shunjun_drake.models` and `shunjun_drake.diagrams` (see
pyproject.toml's `package-dir`). Both are found through importlib.resources,
so a checkout, an editable install and an installed wheel read the same files.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from shunjun_drake.errors import ModelFileError

_PACKAGE_DIR = Path(__file__).resolve().parent


def _data_dir(name: str) -> Path:
    """The folder of the data package `shunjun_drake.<name>` that belongs to this copy of the code.

    importlib.resources answers for an installed wheel (`shunjun_drake/<name>`
    in site-packages) and an editable install (the top-level folder it maps).
    A source tree on sys.path (a checkout run with PYTHONPATH) has the folder
    beside `shunjun_drake/`; that one wins when importlib.resources finds
    another tree's (an editable install of a second checkout answers for the
    name while this copy of the package was imported from the first).
    """
    inside = _PACKAGE_DIR / name         # an installed wheel
    beside = _PACKAGE_DIR.parent / name  # a source tree (checkout, editable install)
    try:
        found = Path(str(resources.files(f"shunjun_drake.{name}"))).resolve()
    except ModuleNotFoundError:
        found = None
    for path in ([found] if found in (inside, beside) else []) + [inside, beside]:
        if path.is_dir():
            return path
    raise ModelFileError(f"the package's `{name}` folder is missing (looked in {inside} and "
                         f"{beside}); reinstall shunjun_drake")


def models_dir() -> Path:
    """The folder of the SDFormat models and package.xml (`package://shunjun_drake/`)."""
    return _data_dir("models")


def diagrams_dir() -> Path:
    """The folder of the shipped scenario files (sim.yaml, real.yaml, ...)."""
    return _data_dir("diagrams")


def shipped_scenarios() -> list[str]:
    """Names of the shipped scenarios (`sim`, `sim_camera`, `real`, ...)."""
    return sorted(p.stem for p in diagrams_dir().glob("*.yaml"))


def scenario_path(name_or_path: str | os.PathLike) -> Path:
    """A scenario file: a path (relative to the working directory) or a shipped name.

    `sim_camera` or `sim_camera.yaml` name a shipped scenario when no such file
    exists in the working directory; `diagrams/sim.yaml` in a checkout is the
    same file as the shipped `sim`.
    """
    path = Path(name_or_path)
    if path.is_file():
        return path
    name = path.name if path.suffix == ".yaml" else path.name + ".yaml"
    if path.parent in (Path("."), Path("diagrams")):
        shipped = diagrams_dir() / name
        if shipped.is_file():
            return shipped
    raise ModelFileError(f"scenario {os.fspath(name_or_path)!r} is neither a file nor a shipped "
                         f"scenario; shipped: {shipped_scenarios()} (in {diagrams_dir()})")
