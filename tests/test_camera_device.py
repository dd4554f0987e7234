"""The RealSense device camera, tested through the vendor's SDK without a camera: frames
rendered by Drake's camera are written as a RealSense recording (pyrealsense2's
software_device + recorder) and played back by the device camera through a normal
pipeline, so the code that reads a real camera is the code under test."""
import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from shunjun_drake.camera import realsense
from shunjun_drake.camera.config import SIM_SERIAL, RealSenseCamera
from shunjun_drake.camera.device import _Track, status_of
from shunjun_drake.camera.rs_record import RealSenseRecorder, scaled_intrinsics
from shunjun_drake.camera.sources import CameraSource
from shunjun_drake.cli import main
from shunjun_drake.errors import CameraDeviceError, ConfigError, MissingExtraError
from shunjun_drake.perception import detect_targets
from shunjun_drake.station.camera import make_camera_scene
from shunjun_drake.station.scenario import load_scenario

pytest.importorskip("pyrealsense2", reason="the RealSense tests need the realsense extra")

REPO = Path(__file__).resolve().parent.parent
N_FRAMES = 4
SKIPPED = 2  # the frame recorded after a gap of one frame number


def _marker_scenario():
    scenario = load_scenario("sim_camera")
    scenario.calibration_marker = True
    return scenario


@pytest.fixture(scope="module")
def rendered():
    """N_FRAMES frames of the simulated camera (marker on the shinai) and its intrinsics."""
    scene, camera = make_camera_scene(_marker_scenario())
    context = scene.CreateDefaultContext()
    sim = Simulator(scene, context)
    sim.Initialize()
    frames = []
    for k in range(N_FRAMES):
        sim.AdvanceTo((k + 0.5) / camera.rate_hz)
        frames.append(scene.GetOutputPort("camera_frame").Eval(context))
    return frames, camera


@pytest.fixture(scope="module")
def recording(rendered, tmp_path_factory):
    """The rendered frames as a RealSense recording, frame number 3 left out (a drop)."""
    frames, camera = rendered
    path = tmp_path_factory.mktemp("rs") / "sim.db3"
    with RealSenseRecorder(path, depth=camera.depth_intrinsics, fps=30,
                           scale=camera.scale) as rec:
        numbers = [rec.write(f, skip=int(k == SKIPPED)) for k, f in enumerate(frames)]
    assert numbers == [1, 2, 4, 5]
    return path


def _play(path, **changes):
    """The camera scene of the marker scenario with the RealSense camera playing `path`."""
    scenario = _marker_scenario()
    scenario.camera = RealSenseCamera(playback=str(path), **changes)
    return make_camera_scene(scenario)


def test_the_recording_plays_back_as_the_simulated_frames(rendered, recording):
    frames, sim_camera = rendered
    scene, camera = _play(recording)
    try:
        # The device's own intrinsics, from the stream profiles: the simulated depth
        # camera's, with its scale error folded into the focal lengths (float32 in the
        # file); the colour stream is registered to the depth grid.
        for got in (camera.depth_intrinsics, camera.color_intrinsics):
            want = scaled_intrinsics(sim_camera.depth_intrinsics, sim_camera.scale)
            assert (got.width, got.height) == (want.width, want.height)
            np.testing.assert_allclose([got.fx, got.fy, got.cx, got.cy],
                                       [want.fx, want.fy, want.cx, want.cy], rtol=1e-6)
        assert camera.serial == SIM_SERIAL and camera.rate_hz == 30.0
        assert set(camera.scale) == {1.0}
        context = scene.CreateDefaultContext()
        sim = Simulator(scene, context)
        sim.Initialize()
        numbers, drops = [], []
        for k, original in enumerate(frames):
            sim.AdvanceTo((k + 0.5) / 30.0)
            frame = scene.GetOutputPort("camera_frame").Eval(context)
            status = scene.GetOutputPort("camera_status").Eval(context)
            assert status.ok and status.frames == k + 1, status
            numbers.append(status.frame_number)
            drops.append(status.drops)
            assert frame.time_s == pytest.approx(k / 30.0)
            # The same points as the simulated cloud, within the depth unit (1 mm).
            valid = np.isfinite(frame.point_cloud_C[..., 2])
            np.testing.assert_array_equal(valid, np.isfinite(original.point_cloud_C[..., 2]))
            assert valid.sum() > 3000
            err = np.abs(frame.point_cloud_C[valid, :3] - original.point_cloud_C[valid, :3])
            assert err[:, 2].max() <= 0.0005 + 1e-6 and err.max() < 0.001
            np.testing.assert_array_equal(frame.confidence, valid.astype(np.float32))
            np.testing.assert_array_equal(frame.color, original.color_registered)  # lossless
            # rs.align maps the registered colour onto itself where there is depth (but
            # for rounding in a few columns, a pixel off).
            same = (frame.color_registered == original.color_registered).all(axis=-1)
            assert same[valid].mean() > 0.97
            # The detections of the recorded frame are the simulated frame's.
            found = {t.kind: t.position_C for t in detect_targets(frame.point_cloud_C)}
            expected = {t.kind: t.position_C for t in detect_targets(original.point_cloud_C)}
            assert set(found) == set(expected) == {"men", "kote", "do"}
            for kind, p in expected.items():
                assert np.linalg.norm(found[kind] - p) < 0.003, kind
        # Frame number 3 never came: one drop, counted when frame 4 arrived.
        assert numbers == [1, 2, 4, 5] and drops == [0, 0, 1, 1]
        # The recording has ended: the next update finds no frame, and the camera is lost
        # (latched) while the last frame is held.
        sim.AdvanceTo(4.5 / 30.0)
        status = scene.GetOutputPort("camera_status").Eval(context)
        assert status.state == "lost" and "ended" in status.error and status.frames == 4
        sim.AdvanceTo(1.0)
        assert scene.GetOutputPort("camera_status").Eval(context).state == "lost"
        assert scene.GetOutputPort("camera_frame").Eval(context).time_s == pytest.approx(0.1)
    finally:
        camera.close()


def test_a_looped_recording_plays_on(recording):
    scene, camera = _play(recording, loop=True)
    try:
        context = scene.CreateDefaultContext()
        sim = Simulator(scene, context)
        sim.Initialize()
        sim.AdvanceTo(12.5 / 30.0)
        status = scene.GetOutputPort("camera_status").Eval(context)
        # Thirteen frames read, into the fourth pass: a new pass numbers its frames anew
        # (no drop), and each pass has the recording's gap (one drop each).
        assert status.ok and status.frames == 13 and status.drops == 3
    finally:
        camera.close()


def test_status_goes_stale_then_lost_as_the_newest_frame_ages():
    track = _Track(frames=5, frame_number=5, t_read_s=1.0, t_start_s=0.0)
    states = [status_of(track, t, 0.2, 1.0, "x").state for t in (1.0, 1.2, 1.21, 2.0, 2.01)]
    assert states == ["ok", "ok", "stale", "stale", "lost"]
    lost = status_of(track, 2.5, 0.2, 1.0, "x")
    assert lost.age_s == pytest.approx(1.5) and "no frame for 1.500 s" in lost.error
    # Before the first frame the camera is not ok, and lost once the wait is too long.
    none = _Track(t_start_s=0.0)
    assert [status_of(none, t, 0.2, 1.0, "x").state for t in (0.0, 1.5)] == ["stale", "lost"]
    # A backend's report latches it lost, whatever the age.
    gone = dataclasses.replace(track, error="the recording ended")
    assert status_of(gone, 1.0, 0.2, 1.0, "x").state == "lost"
    assert math.isinf(status_of(none, 0.0, 0.2, 1.0, "x").age_s)


def test_typed_errors_before_any_frame(recording, tmp_path, monkeypatch):
    with pytest.raises(CameraDeviceError, match="does not exist"):
        CameraSource(RealSenseCamera(playback=str(tmp_path / "none.db3")))
    junk = tmp_path / "junk.db3"
    junk.write_bytes(b"not a recording" * 100)
    with pytest.raises(CameraDeviceError, match="cannot open the RealSense recording .*junk.db3"):
        CameraSource(RealSenseCamera(playback=str(junk)))
    with pytest.raises(CameraDeviceError, match="serial 'sim', not the '123456789012'"):
        CameraSource(RealSenseCamera(playback=str(recording), serial="123456789012"))
    if not realsense.connected_serials():  # no camera on this machine
        with pytest.raises(CameraDeviceError, match="no RealSense camera is connected"):
            CameraSource(RealSenseCamera())
    with pytest.raises(ConfigError, match="lost_after_s"):
        CameraSource(RealSenseCamera(playback=str(recording), stale_after_s=2.0))
    with pytest.raises(ConfigError, match="must end in .db3"):
        RealSenseRecorder(tmp_path / "x.bag", depth=None, fps=30)
    monkeypatch.setattr(realsense, "rs", None)
    with pytest.raises(MissingExtraError, match=r"pip install shunjun_drake\[realsense\]"):
        CameraSource(RealSenseCamera(playback=str(recording)))


@pytest.mark.parametrize("text, field", [
    ("{fps: 0}", "fps"), ("{width: 5}", "width"), ("{color_width: 640}", "color_height"),
    ("{stale_after_s: -1}", "stale_after_s"), ("{serial: 7, fsp: 30}", "fsp"),
])
def test_bad_realsense_configs_name_the_field(text, field):
    with pytest.raises(ConfigError, match=field):
        load_scenario("sim", overrides=f"camera: !RealSenseCamera {text}")


def test_the_package_runs_without_pyrealsense2(recording):
    code = f"""
import sys
sys.modules["pyrealsense2"] = None  # as if the extra were not installed
from shunjun_drake.errors import MissingExtraError
from shunjun_drake.station import load_scenario, make_station
assert make_station(load_scenario("sim")).GetInputPort("position").size() == 5
scenario = load_scenario("sim", overrides="camera: !RealSenseCamera {{playback: '{recording}'}}")
try:
    make_station(scenario)
except MissingExtraError as e:
    print("refused:", e)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "refused: the RealSense camera needs pyrealsense2" in out.stdout
    assert "pip install shunjun_drake[realsense]" in out.stdout


def test_record_realsense_command_writes_a_recording_and_keeps_it(tmp_path, capsys):
    out = tmp_path / "two.db3"
    cmd = ["perceive", "record-realsense", "--scenario", "sim_camera", str(out), "--frames", "2"]
    assert main(cmd) == 0 and out.is_file()
    size = out.stat().st_size
    assert main(cmd) == 2 and "--force" in capsys.readouterr().err  # not replaced
    assert main(cmd + ["--force"]) == 0 and out.stat().st_size == size
    assert main(["perceive", "record-realsense", str(tmp_path / "x.bag"), "-n", "1"]) == 1
    assert "must end in .db3" in capsys.readouterr().err
    scene, camera = _play(out)
    try:
        context = scene.CreateDefaultContext()
        sim = Simulator(scene, context)
        sim.Initialize()
        sim.AdvanceTo(1.5 / 30.0)
        assert scene.GetOutputPort("camera_status").Eval(context).frames == 2
    finally:
        camera.close()


def test_the_benchmark_prints_its_figures_last():
    out = subprocess.run([sys.executable, str(REPO / "benchmarks" / "camera_device.py"),
                          "--frames", "6", "--rendered", "2", "--runs", "1"],
                         capture_output=True, text=True, check=True, cwd=REPO,
                         timeout=120).stdout
    result = json.loads(out.strip().splitlines()[-1])
    assert result["frames_read"] == result["peer_frames_read"] == 6
    assert (result["width"], result["height"]) == (320, 240)
    for key in ("device_camera_fps", "peer_pyrealsense2_fps", "ratio_vs_peer",
                "recording_mb_per_minute"):
        assert result[key] > 0, key
