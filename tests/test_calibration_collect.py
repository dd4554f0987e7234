"""`calibrate collect` on the real station: the ICS emulator's servos in real time, the
marker measured in replayed camera frames; and the refusal without a camera."""
import dataclasses

import numpy as np
import pytest

from shunjun_drake.app.collect import CollectOptions, collect_samples, marker_from_detector
from shunjun_drake.calibration import read_samples
from shunjun_drake.camera.config import ReplayCamera
from shunjun_drake.camera.recording import load_recording
from shunjun_drake.cli import main
from shunjun_drake.ics.emulator import IcsEmulator
from shunjun_drake.station.scenario import load_scenario


@pytest.fixture
def emu():
    with IcsEmulator() as e:
        yield e


def _real(port: str, **changes):
    """The shipped `real` scenario on `port`, with a short soft start."""
    scenario = load_scenario("real")
    scenario.servos = dataclasses.replace(scenario.servos, port=port, soft_start_ramp_s=0.2)
    return dataclasses.replace(scenario, **changes)


@pytest.fixture(scope="module")
def marker_recording(tmp_path_factory):
    """Three frames of the simulated camera with the marker on the shinai in view, recorded
    with `shunjun perceive record` from a user's scenario file."""
    tmp = tmp_path_factory.mktemp("marker")
    scenario = tmp / "marker.yaml"
    scenario.write_text("camera: !SimCamera {}\ncalibration_marker: true\n")
    folder = tmp / "recording"
    assert main(["perceive", "record", "--scenario", str(scenario), "-o", str(folder),
                 "-n", "3"]) == 0
    return folder


def test_collect_on_the_emulated_servos_with_a_replayed_camera(emu, marker_recording, tmp_path):
    markers = [marker_from_detector(f.point_cloud_C) for f in load_recording(marker_recording).frames]
    assert all(m is not None for m in markers)
    scenario = _real(emu.port, camera=ReplayCamera(folder=str(marker_recording)))
    out = tmp_path / "real.jsonl"
    # The replayed marker stays where it was recorded while the arm moves, so the
    # gate against the model's prediction is opened wide.
    samples = collect_samples("real", str(out), n=3, scenario=scenario,
                              options=CollectOptions(initial_gate_m=10.0))
    header, written = read_samples(out, robot="nominal")
    assert header.camera == "ReplayCamera"
    assert len(samples) == len(written) == 3
    t_prev = 0.0
    for s in written:
        # The bus's readings settled on the commanded pose ...
        np.testing.assert_allclose(s.q_measured, s.q_commanded, atol=0.02)
        assert not np.allclose(s.q_measured, scenario.initial_position_rad, atol=0.05)
        # ... and the marker is the detector's in one of the recorded frames.
        assert min(np.linalg.norm(np.asarray(s.marker_C) - m) for m in markers) < 1e-9
        # Real time: every pose takes a visible share of a second of the clock.
        assert s.time_s > t_prev + 0.05
        t_prev = s.time_s
    # The servos were driven through every pose over the bus, and the bus was closed.
    assert emu.commands > 3 * 5 * 10


def test_collect_on_hardware_without_a_camera_refuses_before_moving(emu, tmp_path, capsys):
    out = tmp_path / "none.jsonl"
    scenario_file = tmp_path / "real_no_camera.yaml"
    scenario_file.write_text(f"servos: !IcsServos {{port: {emu.port}}}\ncamera: !NoCamera {{}}\n")
    assert main(["calibrate", "collect", "--scenario", str(scenario_file), "-o", str(out),
                 "-n", "8"]) == 1
    err = capsys.readouterr().err
    assert "camera" in err and "only in simulation" in err
    assert emu.commands == 0 and not out.exists()
