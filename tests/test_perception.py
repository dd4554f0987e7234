"""TargetDetector and its pure steps, on Drake-rendered ToF frames and on analytic points."""

import logging

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from shunjun_drake.camera.config import Distractor, SimCamera
from shunjun_drake.camera.frames import Intrinsics
from shunjun_drake.errors import ConfigError, PerceptionError
from shunjun_drake.kinematics import forward_kinematics, tip_position
from shunjun_drake.perception import (
    DetectorConfig,
    KindConfig,
    TargetDetector,
    crop_mask,
    detect_targets,
    fit_sphere,
    grow_regions,
    in_hsv_range,
    load_detector_config,
    refine_capped_cylinder,
    rgb_to_hsv,
)
from shunjun_drake.robot import resolve_robot
from shunjun_drake.scene.opponent import OpponentPlacement
from shunjun_drake.station.camera import make_camera_scene
from shunjun_drake.station.scenario import Scenario
from tests.truth import opponent_truth_C

RAISED_RAD = [-2.4, 0.0, 0.6, 0.0, 0.0]
DISTRACTORS = [
    Distractor(name="red_cube", kind="box", size=[0.06, 0.06, 0.06], frame="O",
               xyz_m=[0.03, -0.24, 0.36], rpy_deg=[0, 0, 30], rgba=[0.85, 0.08, 0.08, 1.0]),
    Distractor(name="blue_ball", kind="sphere", size=[0.035], frame="O",
               xyz_m=[0.05, -0.2, 0.24], rgba=[0.08, 0.22, 0.85, 1.0]),
]


def render(scenario: Scenario, position_rad=None):
    diagram, camera = make_camera_scene(scenario, position_rad=position_rad)
    ctx = diagram.CreateDefaultContext()
    Simulator(diagram, ctx).Initialize()
    return (diagram.GetOutputPort("camera_frame").Eval(ctx),
            diagram.GetOutputPort("X_WC").Eval(ctx))


@pytest.fixture(scope="module")
def scene_frames():
    """Two opponent poses with the look-alike distractors, the arm out of view."""
    out = []
    for i, pose in enumerate([OpponentPlacement(), OpponentPlacement(distance_m=0.6,
                                                                      lateral_m=0.1,
                                                                      yaw_deg=-20)]):
        sc = Scenario(camera=SimCamera(distractors=DISTRACTORS), opponent=pose, random_seed=i)
        frame, X_WC = render(sc, RAISED_RAD)
        out.append((sc, frame, opponent_truth_C(sc, X_WC)))
    return out


def test_finds_every_target_with_mm_accuracy(scene_frames):
    for _sc, frame, truth in scene_frames:
        targets = detect_targets(frame.point_cloud_C)
        kinds = sorted(t.kind for t in targets)
        assert kinds == ["do", "kote", "men"]  # and neither distractor
        tol = {"men": 0.005, "kote": 0.010, "do": 0.010}
        for t in targets:
            err = np.linalg.norm(t.position_C - truth[t.kind])
            assert err <= tol[t.kind], (t.kind, err)
            # The visible-surface centroid sits >= 2 cm closer to the camera: the fit removes that.
            assert np.linalg.norm(t.centroid_C - truth[t.kind]) > 0.015
            assert t.position_C.shape == (3,) and t.covariance.shape == (3, 3)
            assert np.all(np.linalg.eigvalsh(t.covariance) > 0)
            assert t.color_fraction >= 0.6 and t.point_count >= 25


def test_distractors_are_rejected_by_shape(scene_frames, caplog):
    sc, frame, _ = scene_frames[0]
    with caplog.at_level(logging.DEBUG, logger="shunjun_drake.perception.detector"):
        detect_targets(frame.point_cloud_C)
    text = caplog.text
    assert "men candidate rejected: not round" in text  # the red cube is not round
    assert "do candidate rejected: not a cylinder" in text  # the ball is round, the do straight


def _bulge_cloud(seed=0):
    """A grey wall 0.6 m away with a red half-sphere (r 4.5 cm) bulging out of it: the
    target touches the body along a continuous contour. Ray-cast, 1 mm noise."""
    intr = Intrinsics.from_fov_x(320, 240, 74.0)
    rays = np.concatenate([intr.rays(), np.ones((240, 320, 1), np.float32)], axis=-1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    c, r = np.array([0.05, 0.02, 0.6]), 0.045
    b = rays @ c
    disc = b * b - (c @ c - r * r)
    t_sphere = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
    t_wall = 0.6 / rays[..., 2]
    on_sphere = t_sphere < t_wall
    t = np.where(on_sphere, t_sphere, t_wall)
    rng = np.random.default_rng(seed)
    cloud = np.empty((240, 320, 6), np.float32)
    cloud[..., :3] = rays * (t + rng.normal(scale=0.001, size=t.shape))[..., None]
    cloud[..., 3:] = np.where(on_sphere[..., None], (200, 25, 25), (140, 140, 145))
    return cloud, c


def test_geometry_only_clustering_merges_a_target_touching_the_body():
    """A target touching the grey body: joined by geometry alone, so the seed's 60 % colour
    rule loses it; the colour criteria of region growing keep it apart."""
    cloud, centre = _bulge_cloud()
    geometry_only = DetectorConfig(join_same_hsv_class=False, point_color_threshold=1e4,
                                   region_color_threshold=1e4)
    assert detect_targets(cloud, geometry_only) == []
    rgb_only = DetectorConfig(join_same_hsv_class=False)  # PCL's RegionGrowingRGB criteria
    for cfg in (rgb_only, DetectorConfig()):
        (men,) = detect_targets(cloud, cfg)
        assert men.kind == "men" and np.linalg.norm(men.position_C - centre) < 0.003
    o3d = pytest.importorskip("open3d")
    pts = cloud.reshape(-1, 6)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[:, :3].astype(float)))
    labels = np.asarray(pc.cluster_dbscan(eps=0.012, min_points=10))
    red = in_hsv_range(rgb_to_hsv(pts[:, 3:]), DetectorConfig().kind_config["men"])
    assert red.sum() > 500
    holder = np.bincount(labels[red & (labels >= 0)]).argmax()  # the red points' cluster
    assert red[labels == holder].mean() < 0.6 and (labels == holder).sum() > 20000


def test_marker_on_the_shinai_tip():
    q = [-1.3, 0.0, 2.4, 0.0, -0.35]
    sc = Scenario(camera=SimCamera(), calibration_marker=True, initial_position_rad=q)
    frame, _ = render(sc)
    robot = resolve_robot(sc.true_robot)
    tip_C = np.asarray(sc.camera_pose.scale) * (
        sc.camera_pose.X_AC().inverse() @ tip_position(np.array(q), robot.link_lengths_m,
                                                       robot.offsets))
    (marker,) = detect_targets(frame.point_cloud_C, DetectorConfig(kinds=["marker"]))
    assert marker.kind == "marker"
    assert np.linalg.norm(marker.position_C - tip_C) < 0.004


def test_self_removal_drops_points_on_our_shinai():
    """Red points painted along our shinai vanish when the joint angles are given."""
    robot = resolve_robot("seed_measured")
    q = np.array([-1.3, 0.0, 2.4, 0.0, -0.35])
    X_AC = Scenario().camera_pose.X_AC()
    p, _ = forward_kinematics(q, robot.link_lengths_m, robot.offsets)
    tip, wrist = p[5], p[4]
    s = np.linspace(0.3, 0.9, 300)
    line_A = wrist + s[:, None] * (tip - wrist)
    X_CA = X_AC.inverse()
    pts = (X_CA.rotation().matrix() @ line_A.T).T + X_CA.translation()
    # A sphere-like red blob: points on a 4.5 cm sphere around the shinai's middle.
    rng = np.random.default_rng(0)
    centre = pts[150]
    d = rng.normal(size=(600, 3))
    d = d[d @ -centre > 0][:400]  # the half facing the camera
    blob = centre + 0.045 * d / np.linalg.norm(d, axis=1, keepdims=True)
    cloud = np.full((20, 20, 6), np.nan, np.float32)
    cloud.reshape(-1, 6)[: len(blob), :3] = blob
    cloud[..., 3:] = (217, 20, 20)
    cfg = DetectorConfig(distance_threshold_m=0.05)
    assert {t.kind for t in detect_targets(cloud, cfg)} == {"men"}
    assert detect_targets(cloud, cfg, robot=robot, q=q, X_AC=X_AC) == []


# --------------------------------------------------------------------------
def test_hsv_ranges_wrap_through_red():
    rgb = np.array([[230, 20, 40], [230, 40, 20], [20, 230, 230], [230, 120, 120]], float)
    hsv = rgb_to_hsv(rgb)
    np.testing.assert_allclose(hsv[:, 0], [354.29, 5.71, 180.0, 0.0], atol=0.05)
    red = KindConfig(hue_min_deg=340, hue_max_deg=12, saturation_min=0.5)
    np.testing.assert_array_equal(in_hsv_range(hsv, red), [True, True, False, False])


def test_sphere_fit_removes_the_cap_bias():
    rng = np.random.default_rng(3)
    c = np.array([0.1, 0.05, 0.6])
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d @ (-c / np.linalg.norm(c)) > 0.5]  # the cap the camera sees
    P = c + 0.045 * d + rng.normal(scale=0.002, size=d.shape)
    got, cov, rms = fit_sphere(P, 0.045)
    np.testing.assert_allclose(got, c, atol=0.0015)
    assert np.linalg.norm(P.mean(axis=0) - c) > 0.03
    assert 0.0015 < rms < 0.0025


def capped_cylinder_sdf(P, c, a, radius, length):
    """Signed distance [m] of points (N, 3) from a solid cylinder (centre c, unit axis a)."""
    t = (P - c) @ a
    rho = np.linalg.norm(P - c - t[:, None] * a, axis=1)
    qr, qt = rho - radius, np.abs(t) - 0.5 * length
    out = np.hypot(np.maximum(qr, 0.0), np.maximum(qt, 0.0))
    return np.where(out > 0, out, np.maximum(qr, qt))


def test_capped_cylinder_fit_from_a_visible_end_cap():
    """A horizontal cylinder seen end-on: only its near cap shows; the fit puts the centre
    half a length behind it."""
    up = np.array([0.0, -1.0, 0.0])
    c, a = np.array([0.05, 0.2, 0.5]), np.array([0.0, 0.0, 1.0])
    rng = np.random.default_rng(0)
    rr = 0.022 * np.sqrt(rng.random(300))
    th = rng.random(300) * 2 * np.pi
    cap = c - 0.03 * a + np.column_stack([rr * np.cos(th), rr * np.sin(th), np.zeros(300)])
    P = cap + rng.normal(scale=0.001, size=cap.shape)
    assert np.abs(capped_cylinder_sdf(P, c, a, 0.022, 0.06)).mean() < 0.0015
    start = P.mean(axis=0) + 0.03 * a + np.array([0.004, -0.003, 0.0])
    got, axis, rms = refine_capped_cylinder(P, start, a, 0.022, 0.06, mode="horizontal", up=up,
                                            a0=a, max_turn_deg=45)
    np.testing.assert_allclose(got, c, atol=0.003)


def region_grow(cloud, mask, cfg, classes=None):
    """grow_regions on the masked pixels of an (H, W, 6) cloud: (pixels, labels, n)."""
    pixels = np.flatnonzero(mask)
    cls = None if classes is None else classes.reshape(-1)[pixels]
    labels, n = grow_regions(pixels, cloud.reshape(-1, 6)[pixels], cls, mask.shape[1], cfg)
    return pixels, labels, n


def test_region_growing_separates_touching_colours_and_sizes():
    """Two touching squares of different colour on one plane are two regions; a
    cluster below min_cluster_size is dropped."""
    h, w = 30, 40
    v, u = np.mgrid[0:h, 0:w]
    cloud = np.zeros((h, w, 6), np.float32)
    cloud[..., 0] = u * 0.003
    cloud[..., 1] = v * 0.003
    cloud[..., 2] = 0.6
    cloud[..., 3:] = (217, 20, 20)
    cloud[:, 20:, 3:] = (140, 140, 145)
    cloud[0:2, 0:2, 2] = 0.3  # a 4-point island, closer
    cfg = DetectorConfig(min_cluster_size=8)
    mask = crop_mask(cloud, cfg)
    pixels, labels, n = region_grow(cloud, mask, cfg)
    assert n == 2
    lab = np.full(h * w, -2)
    lab[pixels] = labels
    lab = lab.reshape(h, w)
    assert len(set(lab[5:, :20].ravel())) == 1 and len(set(lab[:, 20:].ravel())) == 1
    assert lab[5, 5] != lab[5, 25] and (lab[0:2, 0:2] == -1).all()


# --------------------------------------------------------------------------
@pytest.mark.parametrize("make", [
    lambda: np.full((240, 320, 6), np.nan, np.float32),
    lambda: np.zeros((240, 320, 6), np.float32),
    lambda: np.where(np.random.default_rng(0).random((240, 320, 1)) < 0.5, np.inf,
                     np.random.default_rng(1).normal(size=(240, 320, 6))).astype(np.float32),
    lambda: np.zeros((2, 2, 6)),
])
def test_bad_frames_give_no_targets(make):
    assert detect_targets(make()) == []


def test_nan_points_inside_a_target_are_ignored(scene_frames):
    sc, frame, truth = scene_frames[0]
    cloud = frame.point_cloud_C.copy()
    rng = np.random.default_rng(0)
    holes = rng.random(cloud.shape[:2]) < 0.2
    cloud[holes, rng.integers(0, 6)] = np.nan
    cloud[rng.random(cloud.shape[:2]) < 0.05, 2] = np.inf
    men = [t for t in detect_targets(cloud) if t.kind == "men"]
    assert len(men) == 1 and np.linalg.norm(men[0].position_C - truth["men"]) < 0.005


@pytest.mark.parametrize("shape", [(240, 320, 3), (76800, 6), (240, 320)])
def test_wrong_shape_is_a_typed_error(shape):
    with pytest.raises(PerceptionError, match=r"expected an organized \(H, W, 6\)"):
        detect_targets(np.zeros(shape, np.float32))


def test_detector_system_survives_a_bad_frame(scene_frames, caplog):
    sc, frame, _ = scene_frames[0]
    builder = DiagramBuilder()
    dut = builder.AddSystem(TargetDetector())
    builder.ExportInput(dut.GetInputPort("point_cloud_C"), "cloud")
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    diagram.get_input_port(0).FixValue(ctx, AbstractValue.Make(frame.point_cloud_C))
    got = dut.GetOutputPort("targets_C").Eval(dut.GetMyContextFromRoot(ctx))
    assert sorted(t.kind for t in got) == ["do", "kote", "men"]
    diagram.get_input_port(0).FixValue(ctx, AbstractValue.Make(np.zeros((3, 3))))
    with caplog.at_level(logging.ERROR, logger="shunjun_drake.perception.detector"):
        assert dut.GetOutputPort("targets_C").Eval(dut.GetMyContextFromRoot(ctx)) == []
    assert "expected an organized" in caplog.text


def test_detector_in_the_station_with_self_removal():
    """TargetDetector wired to the station's camera and measured joint angles."""
    from shunjun_drake.station.builder import make_station
    from shunjun_drake.station.scenario import load_scenario
    sc = load_scenario("diagrams/sim.yaml", overrides="camera: !SimCamera {}")
    builder = DiagramBuilder()
    station = builder.AddSystem(make_station(sc))
    det = TargetDetector.AddToBuilder(builder, station, robot=station.controller_robot,
                                      X_AC=sc.camera_pose.X_AC())
    builder.ExportInput(station.GetInputPort("position"), "position")
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    diagram.GetInputPort("position").FixValue(ctx, sc.initial_position_rad)
    sim.Initialize()
    targets = det.GetOutputPort("targets_C").Eval(det.GetMyContextFromRoot(ctx))
    truth = opponent_truth_C(sc, station.GetOutputPort("X_WC").Eval(
        station.GetMyContextFromRoot(ctx)))
    men = [t for t in targets if t.kind == "men"]
    assert len(men) == 1 and np.linalg.norm(men[0].position_C - truth["men"]) < 0.005


def test_detector_config_from_yaml():
    cfg = load_detector_config(data="max_distance_m: 0.9\nkinds: [marker]\n")
    assert cfg.max_distance_m == 0.9 and cfg.kinds == ["marker"]
    assert cfg.kind_config["men"].radius_m == 0.045  # defaults kept
    with pytest.raises(ConfigError, match="kind `tsuki` has no entry"):
        load_detector_config(data="kinds: [tsuki]\n")
    with pytest.raises(ConfigError, match="min_distance_m"):
        DetectorConfig(min_distance_m=2.0).validate()


def _reference_regions(cloud, mask, classes, cfg):
    """Region growing by plain union-find over every 8-neighbour pair (slow, obvious)."""
    H, W = mask.shape
    parent = list(range(H * W))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i
    pairs = []
    for r in range(H):
        for c in range(W):
            for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
                r2, c2 = r + dr, c + dc
                if 0 <= r2 < H and 0 <= c2 < W and mask[r, c] and mask[r2, c2] \
                        and classes[r, c] == classes[r2, c2]:
                    p, q = cloud[r, c], cloud[r2, c2]
                    near = np.sum((p[:3] - q[:3]) ** 2) <= cfg.distance_threshold_m ** 2
                    if near and np.sum((p[3:] - q[3:]) ** 2) <= cfg.point_color_threshold ** 2:
                        parent[find(r * W + c)] = find(r2 * W + c2)
                    elif near:
                        pairs.append((r * W + c, r2 * W + c2))
    lab = {i: find(i) for i in np.flatnonzero(mask)}
    return lab, pairs


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_region_growing_matches_plain_union_find(seed):
    """The grid algorithm (ndimage interior labels + boundary graph) gives exactly the
    components of the joined pairs, on a noisy frame with depth steps and colour noise
    (colour merge off, so the components themselves are compared)."""
    rng = np.random.default_rng(seed)
    h, w = 24, 30
    v, u = np.mgrid[0:h, 0:w]
    cloud = np.zeros((h, w, 6), np.float32)
    cloud[..., 0], cloud[..., 1] = u * 0.004, v * 0.004
    cloud[..., 2] = 0.6 + 0.03 * (rng.random((h, w)) < 0.15)  # depth steps
    cloud[..., 3:] = 120 + rng.normal(scale=14, size=(h, w, 3))  # colour noise
    mask = rng.random((h, w)) < 0.85
    classes = rng.integers(1, 3, size=(h, w)).astype(np.int8)
    classes[:, : w // 2] = 1
    cfg = DetectorConfig(min_cluster_size=1, region_color_threshold=1e-6)
    pixels, labels, n = region_grow(cloud, mask, cfg, classes)
    ref, _ = _reference_regions(cloud, mask, classes, cfg)
    got = {}
    for p, lab in zip(pixels, labels):
        got.setdefault(lab, set()).add(int(p))
    want = {}
    for p, root in ref.items():
        want.setdefault(root, set()).add(int(p))
    assert n == len(want)
    assert sorted(map(sorted, got.values())) == sorted(map(sorted, want.values()))
