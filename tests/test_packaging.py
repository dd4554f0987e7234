"""The package's data ships with it and is found wherever it runs from (fast checks;
tests/test_wheel.py installs the wheel itself)."""
import fnmatch
import tomllib
from pathlib import Path

import pytest
from pydrake.multibody.parsing import LoadModelDirectives, PackageMap, Parser, ProcessModelDirectives
from pydrake.multibody.plant import MultibodyPlant

from shunjun_drake.cli import build_parser
from shunjun_drake.cli.diagram import default_output
from shunjun_drake.errors import ModelFileError
from shunjun_drake.resources import diagrams_dir, models_dir, scenario_path, shipped_scenarios

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_pyproject_lists_every_package_and_maps_the_data_folders():
    code = {".".join(p.parent.relative_to(ROOT).parts)
            for p in (ROOT / "shunjun_drake").rglob("__init__.py")}
    data = {"shunjun_drake.models", "shunjun_drake.diagrams"}
    assert set(PYPROJECT["packages"]) == code | data, (
        "pyproject.toml [tool.setuptools] packages must name every package under shunjun_drake/")
    assert PYPROJECT["package-dir"] == {"shunjun_drake.models": "models",
                                        "shunjun_drake.diagrams": "diagrams"}


@pytest.mark.parametrize("package,folder", [("shunjun_drake.models", "models"),
                                            ("shunjun_drake.diagrams", "diagrams")])
def test_package_data_covers_every_data_file(package, folder):
    patterns = PYPROJECT["package-data"][package]
    files = [p.name for p in (ROOT / folder).iterdir()
             if p.is_file() and p.suffix not in (".py", ".pyc", ".svg", ".dot")]
    assert files
    for name in files:
        assert any(fnmatch.fnmatch(name, pat) for pat in patterns), (
            f"{folder}/{name} would not ship: add its pattern to [tool.setuptools.package-data]")
    assert any(fnmatch.fnmatch("planning/waypoints.yaml", pat)
               for pat in PYPROJECT["package-data"]["shunjun_drake"])


def test_data_folders_are_this_trees():
    # With PYTHONPATH on a checkout, an editable install of another checkout
    # must not answer for shunjun_drake.models.
    assert models_dir() == ROOT / "models"
    assert diagrams_dir() == ROOT / "diagrams"
    assert {"sim", "sim_camera", "replay", "real"} <= set(shipped_scenarios())


def test_package_xml_resolves_the_package_uris():
    packages = PackageMap.MakeEmpty()
    packages.AddPackageXml(str(models_dir() / "package.xml"))
    assert Path(packages.GetPath("shunjun_drake")) == models_dir()
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(models_dir() / "package.xml"))
    ProcessModelDirectives(LoadModelDirectives(str(models_dir() / "shunjun.dmd.yaml")), plant,
                           parser)
    for name in ("shunjun_arm", "stand", "camera", "opponent"):
        assert plant.HasModelInstanceNamed(name)


def test_scenarios_by_name_or_path_and_a_users_own_file_first(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shipped = diagrams_dir() / "sim_camera.yaml"
    for spec in ("sim_camera", "sim_camera.yaml", "diagrams/sim_camera.yaml"):
        assert scenario_path(spec) == shipped
    (tmp_path / "diagrams").mkdir()
    own = tmp_path / "diagrams" / "sim.yaml"
    own.write_text("random_seed: 3\n")
    assert scenario_path("diagrams/sim.yaml").resolve() == own
    assert scenario_path("sim") == diagrams_dir() / "sim.yaml"
    with pytest.raises(ModelFileError, match="shipped"):
        scenario_path("no_such_scenario")
    with pytest.raises(ModelFileError):
        scenario_path("elsewhere/sim.yaml")


def test_cli_scenario_defaults_are_shipped_names():
    def walk(parser, path):
        for action in parser._actions:
            if "--scenario" in action.option_strings:
                yield " ".join(path), action.default
            if isinstance(action.choices, dict):  # a subparsers action
                for name, sub in action.choices.items():
                    yield from walk(sub, path + [name])
    defaults = dict(walk(build_parser(), []))
    assert {"demo", "run", "diagram", "calibrate collect", "perceive snapshot",
            "perceive record"} <= set(defaults)
    for command, default in defaults.items():
        assert default in shipped_scenarios(), f"`shunjun {command}` defaults to {default!r}"


def test_diagram_output_never_lands_in_the_package(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert default_output("sim") == Path("sim.svg")
    (tmp_path / "mine.yaml").write_text("random_seed: 1\n")
    assert default_output("mine.yaml") == Path("mine.svg")
