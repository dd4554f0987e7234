"""CameraSource: Drake-rendered ToF frames, the noise model, station ports, record, replay."""

import json
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from shunjun_drake.camera.config import Distractor, ReplayCamera, SimCamera
from shunjun_drake.camera.frames import CameraFrame, Intrinsics, depth_intrinsics
from shunjun_drake.camera.recording import RecordingWriter, load_recording
from shunjun_drake.camera.sources import CameraSource, ideal_depth
from shunjun_drake.camera.tof import tof_measurement
from shunjun_drake.errors import ConfigError, PerceptionError
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.camera import make_camera_scene
from shunjun_drake.station.scenario import Scenario, load_scenario
from tests.truth import opponent_truth_C

RAISED_RAD = [-2.4, 0.0, 0.6, 0.0, 0.0]


@pytest.fixture(scope="module")
def sim_frame():
    """One rendered frame of the default scene (the arm raised out of view)."""
    sc = Scenario(camera=SimCamera())
    diagram, camera = make_camera_scene(sc, position_rad=RAISED_RAD)
    ctx = diagram.CreateDefaultContext()
    Simulator(diagram, ctx).Initialize()
    frame = diagram.GetOutputPort("camera_frame").Eval(ctx)
    X_WC = diagram.GetOutputPort("X_WC").Eval(ctx)
    return sc, frame, ideal_depth(diagram, camera, ctx), X_WC


def _pixel(c, intr):
    return int(round(intr.fy * c[1] / c[2] + intr.cy)), int(round(intr.fx * c[0] / c[2] + intr.cx))


def test_sim_frame_shapes_and_units(sim_frame):
    sc, frame, _, _ = sim_frame
    assert frame.color.shape == (480, 640, 3) and frame.color.dtype == np.uint8
    assert frame.color_registered.shape == (240, 320, 3)
    assert frame.depth_m.shape == (240, 320) and frame.depth_m.dtype == np.float32
    assert frame.point_cloud_C.shape == (240, 320, 6)
    assert 0.0 <= frame.confidence.min() and frame.confidence.max() <= 1.0
    # The men's front surface: depth about |centre| - r along the ray, in metres.
    intr = depth_intrinsics(sc.camera)
    men = opponent_truth_C(sc, sim_frame[3])["men"]
    r, c = _pixel(men, intr)
    z = frame.point_cloud_C[r, c, 2]
    assert men[2] - 0.05 < z < men[2] - 0.03
    # Colour is red there.
    red, green, blue = frame.point_cloud_C[r, c, 3:]
    assert red > 120 and green < 60 and blue < 60


def test_scale_error_and_noise_on_a_plane():
    """A wall 0.5 m away: mean measured z = s_z * 0.5; noise grows with distance."""
    intr = Intrinsics.from_fov_x(64, 48, 74.0)
    cfg = SimCamera(depth_width=64, depth_height=48, color_noise_std=0.0)
    grey = np.full((48, 64, 3), 200, np.uint8)
    scale = (1.0, 1.005, 1.0018)
    stds = []
    for z0 in (0.4, 1.0):
        depth = np.full((48, 64), z0, np.float32)
        d, conf, cloud, _ = tof_measurement(depth, grey, intr, cfg, scale,
                                            np.random.default_rng(1))
        inner = cloud[4:-4, 4:-4]
        assert np.isfinite(inner[..., 2]).all()
        np.testing.assert_allclose(np.nanmean(inner[..., 2]), scale[2] * z0, atol=4e-4)
        # y of the points: s_y times the true y (rays are exact).
        y_true = (np.arange(48)[4:-4, None] - intr.cy) / intr.fy * inner[..., 2] / scale[2]
        np.testing.assert_allclose(np.mean(inner[..., 1] / y_true, where=np.abs(y_true) > 0.05),
                                   scale[1], atol=2e-3)
        stds.append(np.std(inner[..., 2]))
    assert stds[1] > 2.5 * stds[0]  # quadratic growth with distance (and lower amplitude)


def test_edges_fly_and_lose_confidence():
    """A step edge: flying pixels between the two depths, low confidence along it."""
    intr = Intrinsics.from_fov_x(64, 48, 74.0)
    cfg = SimCamera(depth_width=64, depth_height=48, flying_pixel_probability=1.0,
                    min_confidence=0.0, no_return_confidence=0.0, noise_floor_m=0.0,
                    noise_quadratic_m_per_m2=0.0)
    depth = np.full((48, 64), 0.8, np.float32)
    depth[:, :32] = 0.4
    grey = np.full((48, 64, 3), 220, np.uint8)
    d, conf, cloud, _ = tof_measurement(depth, grey, intr, cfg, (1, 1, 1),
                                        np.random.default_rng(0))
    edge = d[:, 31:33]
    assert np.mean((edge > 0.41) & (edge < 0.79)) > 0.5  # in between: flying pixels
    assert conf[:, 31:33].mean() < 0.4 * conf[:, 5:25].mean()


def test_dark_and_oblique_surfaces_have_low_confidence():
    """Confidence follows the returned amplitude: albedo * cos(incidence) / z^2."""
    intr = Intrinsics.from_fov_x(64, 48, 74.0)
    cfg = SimCamera(depth_width=64, depth_height=48, color_noise_std=0.0)
    rng = np.random.default_rng(0)
    depth = np.full((48, 64), 1.0, np.float32)
    mid = np.full((48, 64, 3), 120, np.uint8)
    dark = np.full((48, 64, 3), 25, np.uint8)
    c_mid = tof_measurement(depth, mid, intr, cfg, (1, 1, 1), rng)[1][20:28, 28:36]
    c_dark = tof_measurement(depth, dark, intr, cfg, (1, 1, 1), rng)[1][20:28, 28:36]
    np.testing.assert_allclose(c_dark.mean() / c_mid.mean(), 25 / 120, rtol=0.05)
    # The same grey plane turned 70 degrees about the vertical: cos(70) = 0.34.
    th = math.radians(70)
    xr = (np.arange(64, dtype=np.float32) - intr.cx) / intr.fx
    tilted = np.broadcast_to(math.cos(th) / (xr * math.sin(th) + math.cos(th)),
                             (48, 64)).astype(np.float32)
    c_tilt = tof_measurement(tilted, mid, intr, cfg, (1, 1, 1), rng)[1][20:28, 30:34]
    np.testing.assert_allclose(c_tilt.mean() / c_mid.mean(), math.cos(th), rtol=0.1)


def test_camera_body_does_not_occlude(sim_frame):
    _, frame, depth_true, _ = sim_frame
    # Nothing is rendered within 5 cm of the lens (the DS325 box sits behind it).
    assert np.nanmin(np.where(depth_true > 0, depth_true, np.inf)) > 0.05


def test_invalid_points_are_nan(sim_frame):
    _, frame, _, _ = sim_frame
    cloud = frame.point_cloud_C
    low = frame.confidence < SimCamera().min_confidence
    assert np.isnan(cloud[low][:, :3]).all()
    assert np.isfinite(cloud[~low & np.isfinite(frame.depth_m)][:, :3]).all()


def test_station_exports_camera_ports_and_30hz():
    sc = load_scenario("diagrams/sim.yaml", overrides="camera: !SimCamera {}")
    dut = make_station(sc)
    names = {dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())}
    assert {"color_image", "depth_image", "confidence_image", "point_cloud_C",
            "camera_frame", "X_WC"} <= names
    sim = Simulator(dut)
    sim.Initialize()
    sim.AdvanceTo(0.05)
    frame = dut.GetOutputPort("camera_frame").Eval(sim.get_context())
    assert math.isclose(frame.time_s, 1 / 30, abs_tol=1e-9)  # held at the 30 Hz sample
    img = dut.GetOutputPort("depth_image").Eval(sim.get_context())
    assert (img.width(), img.height()) == (320, 240)


def test_distractor_is_rendered():
    d = Distractor(name="red_cube", kind="box", size=[0.06, 0.06, 0.06], frame="O",
                   xyz_m=[0.03, -0.24, 0.36])
    sc = Scenario(camera=SimCamera(distractors=[d]))
    diagram, camera = make_camera_scene(sc, position_rad=RAISED_RAD)
    ctx = diagram.CreateDefaultContext()
    Simulator(diagram, ctx).Initialize()
    frame = diagram.GetOutputPort("camera_frame").Eval(ctx)
    X_CW = diagram.GetOutputPort("X_WC").Eval(ctx).inverse()
    c = X_CW @ (sc.opponent.X_WO() @ np.array(d.xyz_m))
    r, col = _pixel(c, depth_intrinsics(sc.camera))
    np.testing.assert_allclose(frame.point_cloud_C[r, col, 2], c[2] - 0.03, atol=0.02)


def test_bad_sim_camera_config():
    with pytest.raises(ConfigError, match="max_depth_m"):
        SimCamera(min_depth_m=2.0, max_depth_m=1.0).validate()
    with pytest.raises(ConfigError, match=r"distractors\[0\]\.kind` = 'cone'.*'box', 'sphere'"):
        SimCamera(distractors=[Distractor(kind="cone")]).validate()


# --------------------------------------------------------------------------
def _frames(n=3, h=24, w=32):
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        cloud = rng.normal(size=(h, w, 6)).astype(np.float32)
        out.append(CameraFrame(k / 30, rng.integers(0, 255, (48, 64, 3), dtype=np.uint8),
                               rng.integers(0, 255, (h, w, 3), dtype=np.uint8),
                               rng.random((h, w), dtype=np.float32),
                               rng.random((h, w), dtype=np.float32), cloud))
    return out


def _writer(folder, h=24, w=32):
    return RecordingWriter(folder, depth=Intrinsics.from_fov_x(w, h, 74.0),
                           color=Intrinsics.from_fov_x(64, 48, 63.2), rate_hz=30.0)


def test_replay_plays_frames_by_time(tmp_path):
    frames = _frames()
    wr = _writer(tmp_path / "rec")
    for f in frames:
        wr.write(f)
    dut = CameraSource(ReplayCamera(folder=str(tmp_path / "rec"), loop=True))
    sim = Simulator(dut)
    sim.Initialize()
    for t, k in ((0.0, 0), (0.04, 1), (0.07, 2), (0.105, 0)):  # loops after 0.1 s
        sim.AdvanceTo(t)
        got = dut.GetOutputPort("camera_frame").Eval(sim.get_context())
        np.testing.assert_array_equal(got.point_cloud_C, frames[k].point_cloud_C)
        np.testing.assert_array_equal(got.color, frames[k].color)
    cloud = dut.GetOutputPort("point_cloud_C").Eval(sim.get_context())
    assert cloud.shape == (24, 32, 6)


def test_recorder_in_a_simulation_and_replay_in_the_station(tmp_path):
    """Record sim frames with FrameRecorder, then run diagrams/replay.yaml on them."""
    from shunjun_drake.cli.perceive import record_frames
    sc = Scenario(camera=SimCamera())
    assert record_frames(sc, tmp_path / "rec", 2) == 2
    rec = load_recording(tmp_path / "rec")
    np.testing.assert_allclose(rec.times_s, [0.0, 1 / 30])
    meta = json.loads((tmp_path / "rec" / "meta.json").read_text())
    assert meta["depth_intrinsics"]["width"] == 320 and meta["rate_hz"] == 30.0
    replay = load_scenario("diagrams/replay.yaml",
                           overrides=f"camera: !ReplayCamera {{folder: '{tmp_path / 'rec'}'}}")
    dut = make_station(replay)
    sim = Simulator(dut)
    sim.Initialize()
    got = dut.GetOutputPort("point_cloud_C").Eval(sim.get_context())
    np.testing.assert_array_equal(got, rec.frames[0].point_cloud_C)


def test_a_crash_keeps_what_was_recorded(tmp_path):
    wr = _writer(tmp_path)
    for f in _frames(2):
        wr.write(f)
    (tmp_path / ".frame_000002.npz.tmp123").write_bytes(b"half a frame")  # died mid-write
    assert len(load_recording(tmp_path).frames) == 2


def test_a_relative_folder_is_relative_to_the_working_directory(tmp_path, monkeypatch):
    _writer(tmp_path / "run" / "rec").write(_frames(1)[0])
    monkeypatch.chdir(tmp_path / "run")
    assert len(load_recording("rec").frames) == 1
    monkeypatch.chdir(tmp_path)
    # Never looked up elsewhere: not beside the checkout's models/ nor the package's camera/.
    for name in ("rec", "models", "camera"):
        with pytest.raises(PerceptionError, match=f"replay folder {name} does not exist"):
            load_recording(name)


def test_recorder_refuses_a_used_folder(tmp_path):
    wr = _writer(tmp_path)
    wr.write(_frames(1)[0])
    with pytest.raises(PerceptionError, match="already holds 1 frames"):
        _writer(tmp_path)


@pytest.mark.parametrize("damage, message", [
    ("nofolder", "does not exist"),
    ("nometa", "has no meta.json"),
    ("badjson", "meta.json:1:2: not JSON"),
    ("badformat", "`format` must be"),
    ("badintrinsics", "field `depth_intrinsics` lacks the fields \\['height'"),
    ("noframes", "no frame_\\*.npz"),
    ("badshape", "frame_000000.npz: `depth_m` has shape"),
    ("missingarray", "frame_000000.npz lacks the arrays \\['confidence'\\]"),
    ("notnpz", "frame_000000.npz is not a readable .npz"),
])
def test_malformed_replay_folder_names_the_file(tmp_path, damage, message):
    folder = tmp_path / "rec"
    if damage != "nofolder":
        wr = _writer(folder)
        if damage != "noframes":
            wr.write(_frames(1)[0])
        meta = folder / "meta.json"
        frame = folder / "frame_000000.npz"
        if damage == "nometa":
            meta.unlink()
        elif damage == "badjson":
            meta.write_text("{not json")
        elif damage == "badformat":
            meta.write_text(json.dumps({"format": "png", "version": 1}))
        elif damage == "badintrinsics":
            m = json.loads(meta.read_text())
            m["depth_intrinsics"] = {"width": 32}
            meta.write_text(json.dumps(m))
        elif damage in ("badshape", "missingarray"):
            z = dict(np.load(frame))
            if damage == "badshape":
                z["depth_m"] = np.zeros((5, 5), np.float32)
            else:
                del z["confidence"]
            np.savez(frame, **z)
        elif damage == "notnpz":
            frame.write_bytes(b"garbage")
    with pytest.raises(PerceptionError, match=message):
        CameraSource(ReplayCamera(folder=str(folder)))
