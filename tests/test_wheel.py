"""The wheel runs once installed: built from the tree, installed into a fresh virtual
environment (dependencies from PyPI; pip's cache makes it quick) and run from an
empty directory with PYTHONPATH unset, so nothing comes from the source tree.

Slow (a minute or two with a warm pip cache): `python -m pytest -q -m slow tests/test_wheel.py`.
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
#: What the build reads from the tree; anything else it needed would be a packaging bug.
BUILD_INPUTS = ("pyproject.toml", "README.md", "shunjun_drake", "models", "diagrams")


def _run(cmd, *, cwd, env, timeout_s, check=True) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout_s)
    if check and proc.returncode != 0:
        pytest.fail(f"{' '.join(map(str, cmd))} exited {proc.returncode}\n--- stdout\n"
                    f"{proc.stdout[-4000:]}\n--- stderr\n{proc.stderr[-4000:]}")
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(bin folder, empty working directory, environment, timings) of the installed wheel."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc")
    for name in BUILD_INPUTS:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=ignore)
        else:
            shutil.copy2(path, src / name)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    work = tmp / "work"
    work.mkdir()
    timings = {}
    t0 = time.perf_counter()
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", tmp / "dist", src],
         cwd=work, env=env, timeout_s=600)
    (wheel,) = (tmp / "dist").glob("shunjun_drake-*.whl")
    timings["build_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", venv], cwd=work, env=env, timeout_s=300)
    _run([venv / "bin" / "python", "-m", "pip", "install", "-q", wheel], cwd=work, env=env,
         timeout_s=1800)
    timings["install_s"] = time.perf_counter() - t0
    return venv / "bin", work, env, timings


def test_installed_package_reads_its_own_data(installed, capsys):
    bin_dir, work, env, timings = installed
    with capsys.disabled():
        print(f"\n  wheel built in {timings['build_s']:.1f} s, venv + install in "
              f"{timings['install_s']:.1f} s")
    site = bin_dir.parent / "lib"
    out = _run([bin_dir / "python", "-c", """
import json, shunjun_drake
from pydrake.multibody.parsing import LoadModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import MultibodyPlant
from shunjun_drake.resources import diagrams_dir, models_dir, scenario_path, shipped_scenarios
plant = MultibodyPlant(0.0)
parser = Parser(plant)
parser.package_map().AddPackageXml(str(models_dir() / "package.xml"))
ProcessModelDirectives(LoadModelDirectives(str(models_dir() / "shunjun.dmd.yaml")), plant, parser)
print(json.dumps({"package": shunjun_drake.__file__, "models": str(models_dir()),
                  "diagrams": str(diagrams_dir()), "scenarios": shipped_scenarios(),
                  "sim_camera": str(scenario_path("diagrams/sim_camera.yaml")),
                  "opponent": plant.HasModelInstanceNamed("opponent")}))
"""], cwd=work, env=env, timeout_s=120).stdout
    found = json.loads(out.strip().splitlines()[-1])
    for key in ("package", "models", "diagrams", "sim_camera"):
        assert Path(found[key]).resolve().is_relative_to(site.resolve()), (key, found[key])
    assert {"sim", "sim_camera", "replay", "real"} <= set(found["scenarios"])
    assert found["opponent"]


def test_installed_demo_strikes_a_valid_men(installed, capsys):
    bin_dir, work, env, _ = installed
    t0 = time.perf_counter()
    proc = _run([bin_dir / "shunjun", "demo", "--poses", "12", "--techniques", "men"], cwd=work,
                env=env, timeout_s=900)
    wall = time.perf_counter() - t0
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    with capsys.disabled():
        print(f"\n  installed `shunjun demo --poses 12 --techniques men`: {wall:.1f} s "
              f"({figures['calibration_samples']} calibration samples)")
    assert figures["results"] == {"men": "valid_hit"}, figures
    assert figures["valid_hits"] == 1
    assert list(work.iterdir()) == []   # nothing written to the working directory


def test_installed_run_drives_the_emulated_servos(installed):
    bin_dir, work, env, _ = installed
    emulator = subprocess.Popen([bin_dir / "shunjun", "servo", "emulate"], cwd=work, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = emulator.stdout.readline().strip()
        assert port.startswith("/dev/"), (port, emulator.poll())
        proc = _run([bin_dir / "shunjun", "run", "--port", port, "--motion", "home", "--hold",
                     "0.5"], cwd=work, env=env, timeout_s=300)
        figures = json.loads(proc.stdout.strip().splitlines()[-1])
    finally:
        emulator.send_signal(signal.SIGINT)
        try:
            emulator.wait(timeout=10)
        except subprocess.TimeoutExpired:
            emulator.kill()
            emulator.wait()
    assert figures["backend"] == "ics" and figures["mode"] == "running", figures
    assert max(figures["failures"]) == 0 and figures["rejected_commands"] == 0
    assert min(figures["transactions"]) > 0
