"""Detection of other teams' robots (the opponent family), look-alikes, and the survey."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from shunjun_drake.camera.config import SimCamera
from shunjun_drake.cli import main as cli_main
from shunjun_drake.errors import ConfigError, PerceptionError
from shunjun_drake.perception import (
    DetectorConfig,
    detect_targets,
    profile_detector_config,
    survey_opponent,
)
from shunjun_drake.perception.locate import locate
from shunjun_drake.planning.model import target_shapes
from shunjun_drake.rules import TARGET_KINDS
from shunjun_drake.scene.family import opponent_member
from shunjun_drake.scene.opponent import OpponentPlacement
from shunjun_drake.scene.profile import load_profile, save_profile
from shunjun_drake.station.camera import make_camera_scene
from shunjun_drake.station.scenario import Scenario
from tests.truth import opponent_truth_C

RAISED_RAD = [-2.4, 0.0, 0.6, 0.0, 0.0]
#: Members with a box kote and a plate do (13), a box do (3), a plate do (8); each has a
#: red look-alike (box or cylinder) and a blue or yellow ball.
MEMBERS = (13, 3, 8)


def _frame(member: int, seed: int = 0, yaw_deg: float = 0.0, distance_m: float = 0.5,
           lateral_m: float = 0.0):
    sc = Scenario(camera=SimCamera(), random_seed=seed,
                  opponent=OpponentPlacement(member=member, yaw_deg=yaw_deg,
                                             distance_m=distance_m, lateral_m=lateral_m))
    diagram, _ = make_camera_scene(sc, position_rad=RAISED_RAD)
    ctx = diagram.CreateDefaultContext()
    Simulator(diagram, ctx).Initialize()
    cloud = np.array(diagram.GetOutputPort("camera_frame").Eval(ctx).point_cloud_C)
    return sc, cloud, opponent_truth_C(sc, diagram.GetOutputPort("X_WC").Eval(ctx))


@pytest.fixture(scope="module")
def member_frames():
    return {m: _frame(m) for m in MEMBERS}


def _decoy_centres_C(sc, truth) -> list[np.ndarray]:
    """The member's decoys in C (from a target's truth and the O-frame offsets)."""
    spec = opponent_member(sc.opponent.member)
    parts = {p.name: p for p in spec.parts}
    # C from O: fit the rigid map of the three target centres (exact: no noise in truth)
    P_O = np.array([spec.target(k).xyz_O for k in TARGET_KINDS])
    P_C = np.array([truth[k] for k in TARGET_KINDS])
    mo, mc = P_O.mean(axis=0), P_C.mean(axis=0)
    u, _, vt = np.linalg.svd((P_C - mc).T @ (P_O - mo))
    R = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
    return [mc + R @ (np.array(parts[d].xyz) - mo) for d in spec.decoys]


def test_any_members_targets_are_found_within_the_figures(member_frames):
    """Box kote, plate and box do, spheres of other sizes: found, within 10 mm (kote:
    12 mm, its far end hidden), shape family and size right, no decoy taken."""
    for member, (_sc, cloud, truth) in member_frames.items():
        spec = opponent_member(member)
        targets = detect_targets(cloud)
        assert sorted(t.kind for t in targets) == ["do", "kote", "men"], member
        for t in targets:
            truth_t = spec.target(t.kind)
            err = np.linalg.norm(t.position_C - truth[t.kind])
            assert err <= (0.012 if t.kind == "kote" else 0.008), (member, t.kind, err)
            expected = "cylinder" if truth_t.shape == "plate" else truth_t.shape
            assert t.shape == expected, (member, t.kind, t.shape)
            assert abs(t.radius_m - truth_t.radius_m) <= 0.006, (member, t.kind, t.radius_m)
            if t.kind == "do":
                assert abs(t.length_m - truth_t.length_m) <= 0.01, (member, t.length_m)


@pytest.mark.parametrize("member, placement", [
    (41, (0.468, 0.046, 9.0)),  # a box kote 31 mm long, 76 mm across: its near face and top
    (38, (0.5, 0.0, 0.0)),      # a cylinder kote 79 mm long, near the shipped one's radius
])
def test_a_kote_of_any_length_is_located_along_its_axis(member, placement):
    """The kote's length is measured along its fitted axis, from the near face to the
    points' far end (Drake's renderer, the ToF noise): its centre lies within 7 mm, its
    length within 12 mm (the old fit held a short fat kote at the prior's 60 mm, 15 mm
    behind, and took a long one near the shipped radius for the shipped one)."""
    distance_m, lateral_m, yaw_deg = placement
    _sc, cloud, truth = _frame(member, yaw_deg=yaw_deg, distance_m=distance_m,
                               lateral_m=lateral_m)
    spec = opponent_member(member).target("kote")
    (kote,) = [t for t in detect_targets(cloud) if t.kind == "kote"]
    assert np.linalg.norm(kote.position_C - truth["kote"]) <= 0.007, kote.position_C
    assert abs(kote.length_m - spec.length_m) <= 0.012, (kote.length_m, spec.length_m)


@pytest.mark.parametrize("seed, placement", [
    # (benchmarks/opponents.py's placements of member 0 with --seed 2 and 1)
    (6, (0.493263, 0.016930, -2.316460)),  # the bottom edge cuts it 20 mm below centre
    (3, (0.5328, -0.0091, 1.488)),  # 43 mm below centre
])
def test_a_do_cut_by_the_image_border_hangs_from_its_top(seed, placement):
    """The shipped opponent's do, its bottom cut off by the image's border (Drake's
    renderer, the ToF noise): no cap shows, so its centre along the axis is set half
    its length below the points' top, within 4 mm (the fit left it free and it drifted
    up to 37 mm up; a do strike aimed there misses or fouls)."""
    distance_m, lateral_m, yaw_deg = placement
    _sc, cloud, truth = _frame(0, seed, yaw_deg=yaw_deg, distance_m=distance_m,
                               lateral_m=lateral_m)
    (do,) = [t for t in detect_targets(cloud) if t.kind == "do"]
    assert np.linalg.norm(do.position_C - truth["do"]) <= 0.004, do.position_C - truth["do"]


def _box_surface_seen(centre, R, size, step=0.0015, noise_m=0.0015, seed=0):
    """Points of a box's faces that face the camera at C's origin (R's columns: its axes;
    size: its full extents), with depth noise along the rays."""
    rng = np.random.default_rng(seed)
    pts = []
    for k in range(3):
        for sign in (-1.0, 1.0):
            n = sign * R[:, k]
            face = centre + 0.5 * size[k] * n
            if n @ face >= 0:
                continue  # faces away from the camera
            i, j = [x for x in range(3) if x != k]
            u = np.arange(-size[i] / 2, size[i] / 2, step)
            w = np.arange(-size[j] / 2, size[j] / 2, step)
            U, V = np.meshgrid(u, w)
            pts.append(face + U.reshape(-1, 1) * R[:, i] + V.reshape(-1, 1) * R[:, j])
    P = np.concatenate(pts)
    ray = P / np.linalg.norm(P, axis=1, keepdims=True)
    return P + rng.normal(0.0, noise_m, (len(P), 1)) * ray


def test_a_short_wide_dipping_box_kote_is_located_with_its_length_and_dip():
    """A kote box 31 mm long and 76 mm across, dipping 25 deg toward us, its near face and
    top seen: its length (not the prior's 60 mm) and centre, within 3 mm."""
    kc = DetectorConfig().kind_config["kote"]
    up = np.asarray(DetectorConfig().up_C, float)
    up /= np.linalg.norm(up)
    centre = np.array([0.05, 0.08, 0.5])
    toward = -(centre - (centre @ up) * up)
    toward /= np.linalg.norm(toward)
    tilt = np.radians(25.0)
    axis = np.cos(tilt) * toward - np.sin(tilt) * up  # toward us and down to its tip
    side = np.cross(up, axis)
    side /= np.linalg.norm(side)
    R = np.column_stack([axis, side, np.cross(axis, side)])
    P = _box_surface_seen(centre, R, (0.031, 0.076, 0.076))
    t = locate(P, "kote", kc, up, 1.0)
    assert t is not None and t.shape == "box"
    assert np.linalg.norm(t.position_C - centre) <= 0.003, t.position_C - centre
    assert abs(t.length_m - 0.031) <= 0.003, t.length_m
    assert abs(abs(t.axis_C @ axis) - 1.0) <= 1 - np.cos(np.radians(3.0)), t.axis_C @ axis


def test_look_alikes_of_target_colours_are_rejected(member_frames):
    """Every member here carries decoys (a red box or cylinder, a blue or yellow ball):
    no detection lies near one."""
    for member, (sc, cloud, truth) in member_frames.items():
        decoys = _decoy_centres_C(sc, truth)
        assert decoys, member
        for t in detect_targets(cloud):
            assert min(np.linalg.norm(t.position_C - d) for d in decoys) > 0.03, (member, t)


def test_a_red_box_alone_is_not_a_men():
    """A ray-cast red cube 6 cm across, two faces and its top in view: no men."""
    from tests.test_perception import _bulge_cloud  # the grey wall at 0.6 m
    cloud, _ = _bulge_cloud()
    H, W, _ = cloud.shape
    cloud[..., 3:] = (140, 140, 145)
    rays = cloud[..., :3] / cloud[..., 2:3]
    # a cube turned 30 deg about the vertical (C's y), centre 0.5 m ahead
    R = np.array([[np.cos(0.5), 0, np.sin(0.5)], [0, 1, 0], [-np.sin(0.5), 0, np.cos(0.5)]])
    c, h = np.array([0.0, 0.0, 0.5]), 0.03
    o = R.T @ -c
    d = rays.reshape(-1, 3) @ R
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-h - o) / d, (h - o) / d
    near = np.nanmax(np.minimum(t1, t2), axis=1)
    far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (near <= far) & (near > 0)
    pts = cloud.reshape(-1, 6)
    rng = np.random.default_rng(1)
    pts[hit, :3] = rays.reshape(-1, 3)[hit] * (near[hit] + rng.normal(0, 0.001, hit.sum()))[:, None]
    pts[hit, 3:] = (200, 25, 25)
    assert hit.sum() > 500
    assert [t for t in detect_targets(pts.reshape(H, W, 6)) if t.kind == "men"] == []


def test_survey_round_trips_and_aims_the_planner_at_the_measured_surface(tmp_path):
    member = 15  # a men of 31 mm, a box kote and a box do: far from our own sizes
    spec = opponent_member(member)
    clouds = [_frame(member, seed)[1] for seed in (0, 1)]
    dut = survey_opponent(clouds)
    assert set(dut.targets) == set(TARGET_KINDS) and dut.frames == 2
    assert dut.obstacles  # the body, the arm, the shinai
    path = save_profile(dut, tmp_path / "profile.yaml")
    assert load_profile(path) == dut
    # the planner's aim: the measured size, not our own opponent's
    measured, shipped = target_shapes(0, dut), target_shapes(0)
    truth = spec.target("men").radius_m
    assert abs(measured["men"].radius_m - truth) <= 0.003
    assert abs(shipped["men"].radius_m - truth) >= 0.01
    truth = spec.target("do").length_m  # 77 mm, ours 120 mm
    assert abs(measured["do"].length_m - truth) <= 0.008
    assert abs(shipped["do"].length_m - truth) >= 0.03
    assert measured["do"].kind == "box" and measured["kote"].kind == "box"
    # and detection with the profile as its prior is as good as without
    cfg = profile_detector_config(dut)
    assert cfg.kind_config["men"].radius_m == dut.targets["men"].radius_m
    assert cfg.kind_config["do"].shapes == ["box"]
    sc, cloud, truth = _frame(member, 2)
    for t in detect_targets(cloud, cfg):
        assert np.linalg.norm(t.position_C - truth[t.kind]) <= 0.012, t.kind


def test_bad_profiles_and_frames_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="radius_m"):
        load_profile(data="targets: {men: {shape: sphere, radius_m: -1}}")
    with pytest.raises(ConfigError, match="expected a target kind"):
        load_profile(data="targets: {tsuki: {shape: sphere}}")
    with pytest.raises(PerceptionError, match="at least one frame"):
        survey_opponent([])
    empty = np.full((24, 32, 6), np.nan, np.float32)
    with pytest.raises(PerceptionError, match="no target found"):
        survey_opponent([empty])


def test_perceive_survey_writes_a_profile_and_keeps_an_existing_one(tmp_path, capsys):
    out = tmp_path / "p.yaml"
    assert cli_main(["perceive", "survey", "--scenario", "sim_camera", "-n", "1",
                     "-o", str(out)]) == 0
    profile = load_profile(out)
    assert abs(profile.targets["men"].radius_m - 0.045) <= 0.003
    assert '"targets"' in capsys.readouterr().out.splitlines()[-1]
    before = out.read_text()
    assert cli_main(["perceive", "survey", "--scenario", "sim_camera", "-n", "1",
                     "-o", str(out)]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert out.read_text() == before


def test_default_config_documents_the_family_ranges():
    """The defaults' gates hold the family's documented ranges (scene/family.py)."""
    from shunjun_drake.scene import family
    kinds = DetectorConfig().kind_config
    for kind, (r, n) in {"men": (family.MEN_RADIUS_RANGE_M, None),
                         "kote": (family.KOTE_RADIUS_RANGE_M, family.KOTE_LENGTH_RANGE_M),
                         "do": (family.DO_RADIUS_RANGE_M, family.DO_LENGTH_RANGE_M)}.items():
        kc = kinds[kind]
        assert kc.radius_min_m < r[0] and kc.radius_max_m > r[1], kind
        if n:
            assert kc.length_min_m < n[0] and kc.length_max_m > n[1], kind
        assert set(kc.family()) | ({"plate"} if kind == "do" else set()) >= set(
            family.KIND_SHAPES[kind]) - {"plate"}
    assert dataclasses.replace(kinds["men"]).not_shapes == ["box", "cylinder"]
