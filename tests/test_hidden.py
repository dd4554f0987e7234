"""The opponent's shinai where the camera cannot see it (perception/hidden.py): the fan of
sticks from the kote that the depth image leaves possible holds the true shinai -- one
held low out of the image's bottom, one raised in view -- and is narrow where the camera
sees it; the planner refuses a swing that meets too many of them (hidden_risk.py)."""

import dataclasses
import json

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator

from shunjun_drake.app.bout_survey import hidden_shinai_A
from shunjun_drake.app.sweep import SweepOptions, draw_placements
from shunjun_drake.calibration.system import target_to_arm
from shunjun_drake.camera.config import SimCamera
from shunjun_drake.camera.frames import depth_intrinsics
from shunjun_drake.perception import DetectorConfig, detect_targets
from shunjun_drake.perception.hidden import (
    HiddenShinaiConfig,
    kote_front_C,
    pinhole_of_cloud,
    possible_sticks,
)
from shunjun_drake.perception.survey import survey_opponent
from shunjun_drake.planning.hidden_risk import sticks_met_by
from shunjun_drake.robot import CHUDAN_RAD, RobotParams
from shunjun_drake.rules import TARGET_KINDS
from shunjun_drake.scene.family import opponent_member
from shunjun_drake.station.camera import make_camera_scene
from shunjun_drake.station.scenario import Scenario
from tests.test_bout import true_calibration

#: The survey's posture: the arm raised out of the camera's view.
RAISED_RAD = [-2.4, 0.0, 0.6, 0.0, 0.0]


def _survey_view(member: int):
    """(cloud, the member's true shinai as 21 points in A, its HiddenSticks in A, T)."""
    pose = dataclasses.replace(
        draw_placements(SweepOptions(placements=1, placement_per_member=True), member)[0],
        member=member)
    scenario = Scenario(camera=SimCamera(), opponent=pose, random_seed=0)
    diagram, _ = make_camera_scene(scenario, position_rad=RAISED_RAD)
    context = diagram.CreateDefaultContext()
    Simulator(diagram, context).Initialize()
    cloud = np.ascontiguousarray(diagram.GetOutputPort("camera_frame").Eval(context).point_cloud_C)
    X_WC = diagram.GetOutputPort("X_WC").Eval(context)
    T = true_calibration("nominal").transform()
    X_AC = RigidTransform(RotationMatrix(T.R.T), T.camera_position_A())
    robot, cfg = RobotParams(), DetectorConfig()
    q = np.array(RAISED_RAD)
    profile = survey_opponent([cloud], cfg, robot=robot, q=q, X_AC=X_AC)
    targets_A = {t.kind: target_to_arm(t, T)
                 for t in detect_targets(cloud, cfg, robot=robot, q=q, X_AC=X_AC)
                 if t.kind in TARGET_KINDS}
    sticks = hidden_shinai_A(cloud, profile, targets_A, T, robot, [q, CHUDAN_RAD], X_AC)
    shinai = next(p for p in opponent_member(member).parts if p.name == "shinai")
    X_CP = X_WC.inverse() @ pose.X_WO() @ RigidTransform(RollPitchYaw(shinai.rpy), shinai.xyz)
    s = np.linspace(-shinai.size[1] / 2, shinai.size[1] / 2, 21)
    truth_A = np.array([T.to_arm(X_CP @ np.array([0.0, 0.0, v])) for v in s])
    return cloud, truth_A, sticks, T


def _near(sticks, points, within_m: float = 0.03) -> np.ndarray:
    """(N,) bool: each point within within_m of some stick (the kote's front end, where
    they start, is measured to about a centimetre; the sticks are a few degrees apart)."""
    return np.array([sticks_met_by(sticks, p[None], np.zeros(1),
                                   within_m - sticks.radius_m).any() for p in points])


@pytest.mark.parametrize("member", [14, 25])
def test_a_shinai_held_low_out_of_the_image_lies_in_the_fan(member):
    """Members 14 and 25 hold the shinai forward and down: 5 and 0 of its 21 samples are
    in the image (25: not even its tsuba), and their do strikes were fouls on it. Every
    sample of the true shinai lies within 3 cm of a stick of the fan."""
    _, truth_A, sticks, _ = _survey_view(member)
    assert opponent_member(member).guard == "low" and len(sticks.ends) > 30
    assert sticks.starts.shape == sticks.ends.shape
    assert _near(sticks, truth_A).all()


def test_a_shinai_in_view_leaves_a_narrow_fan_along_it():
    """Member 2 raises its shinai in the camera's view: the fan still holds it, in a
    tenth of the sticks a shinai held low out of view leaves (member 25)."""
    _, truth_A, sticks, _ = _survey_view(2)
    assert _near(sticks, truth_A).all()
    _, _, low, _ = _survey_view(25)
    assert len(sticks.ends) < 0.15 * len(low.ends)


def test_sticks_through_free_space_are_cut_or_ruled_out():
    """A wall 60 cm out, nothing else returned: sticks from a root 40 cm out toward the
    camera pass through seen free space, and none is left; sticks behind the wall's
    measured surface are left whole; an image of no return at all leaves every stick in
    the cone but the ones the floor cuts shorter than the shortest shinai."""
    intr = depth_intrinsics(SimCamera())
    v, u = np.mgrid[0:intr.height, 0:intr.width]
    z = np.full(u.shape, 0.6)
    cloud = np.dstack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z,
                       np.zeros((*u.shape, 3))]).astype(np.float32)
    fx, cx, fy, cy = pinhole_of_cloud(cloud)
    assert abs(fx - intr.fx) < 1e-3 and abs(cy - intr.cy) < 1e-3
    root = np.array([0.0, 0.0, 0.4])
    cfg = HiddenShinaiConfig()
    toward_camera, lengths = possible_sticks(cloud, root, [0.0, 0.0, -1.0], config=cfg)
    assert len(toward_camera) == 0
    behind, lengths = possible_sticks(cloud, np.array([0.0, 0.0, 0.65]), [0.0, 0.0, 1.0],
                                      config=cfg)
    assert len(behind) > 100 and np.all(lengths == cfg.reach_m)
    # No return anywhere: nothing is known, so nothing is ruled out by the image; the
    # floor 10 cm below the root cuts the steep sticks shorter, and rules out those it
    # cuts shorter than the shortest shinai.
    empty = cloud.copy()
    empty[..., :3] = np.nan
    every, lengths = possible_sticks(empty, root, [0.0, 0.0, -1.0], config=cfg)
    assert len(every) > 100 and np.all(lengths == cfg.reach_m)
    up = np.array([0.0, -1.0, 0.0])                      # C's y is down
    floor = (root - 0.1 * up, up)
    cut, cut_lengths = possible_sticks(empty, root, [0.0, 0.0, -1.0], floor_C=floor,
                                       config=cfg)
    assert 0 < len(cut) < len(every) and (cut_lengths < cfg.reach_m).any()
    ends = root + cut_lengths[:, None] * cut
    assert np.all((ends - floor[0]) @ up >= cfg.radius_m)
    assert np.all(cut_lengths >= cfg.min_length_m)
    assert kote_front_C([0, 0, 0.5], [0, 0, 1], 0.06)[2] == pytest.approx(0.47)


def test_a_swing_meeting_too_many_possible_sticks_is_refused():
    """Sticks laid across where the do strike's wrist passes (from a root beside it):
    the plan without them meets every one; with them the planner refuses that swing
    and takes another that meets at most max_hidden_risk of them, or none; sticks far
    from every swing leave the plan as it was, its risk 0."""
    from shunjun_drake import scene
    from shunjun_drake.geometry import HiddenSticks
    from shunjun_drake.kinematics import forward_kinematics
    from shunjun_drake.planning.hidden_risk import hidden_risk
    from shunjun_drake.planning.model import PlanningModel
    from shunjun_drake.planning.planner import try_plan_strike
    from shunjun_drake.planning.strike import PlannerOptions, StrikePlan, StrikeRequest

    placement = scene.OpponentPlacement()
    bare = PlanningModel(RobotParams(), opponent=placement)
    request = StrikeRequest("do", list(bare.target_centre_O_to_A("do")), "", 1)
    plan = try_plan_strike(request, model=bare)
    assert isinstance(plan, StrikePlan)
    # The wrist (p4) at the swing's middle, and sticks through it from 10 cm beside it.
    t = 0.5 * plan.contact_time_s
    q = bare.to_true(plan.trajectory.value(t).ravel())
    wrist = forward_kinematics(q[None], bare.robot.link_lengths_m)[0][0, 4]
    root = wrist + np.array([0.0, 0.0, 0.10])
    rng = np.random.default_rng(0)
    across = wrist + 0.01 * rng.standard_normal((40, 3)) - 0.2 * (root - wrist)
    far = root + np.array([0.0, 0.0, 0.5]) + 0.01 * rng.standard_normal((40, 3))
    sticks = HiddenSticks(np.tile(root, (len(across), 1)), across, 0.011)
    model = PlanningModel(RobotParams(), opponent=placement, hidden_sticks=sticks)
    assert hidden_risk(model, _true_traj(plan, bare)) == 1.0
    out = try_plan_strike(request, model=model)
    if isinstance(out, StrikePlan):
        assert out.figures["hidden_risk"] <= PlannerOptions().max_hidden_risk
        assert hidden_risk(model, _true_traj(out, model)) <= PlannerOptions().max_hidden_risk
    else:
        assert "unseen shinai" in out.message
    far_model = PlanningModel(RobotParams(), opponent=placement,
                              hidden_sticks=HiddenSticks(far - 0.2 * (far - far[0]), far, 0.011))
    same = try_plan_strike(request, model=far_model)
    assert isinstance(same, StrikePlan) and same.figures["hidden_risk"] == 0.0
    assert same.contact_time_s == pytest.approx(plan.contact_time_s)


def _true_traj(plan, model):
    from shunjun_drake.planning.spline import HermiteSpline
    return HermiteSpline.from_trajectory(plan.trajectory).offset(model.robot.offsets)


def test_the_sticks_met_are_those_some_point_comes_within_reach_of():
    """The compiled scan against the brute-force distances of every point to every
    segment, on random sticks and points (some met, some not)."""
    from shunjun_drake.geometry import HiddenSticks

    rng = np.random.default_rng(1)
    d = rng.standard_normal((60, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    sticks = HiddenSticks(0.05 * d, 0.3 * d, 0.01)
    P = rng.uniform(-0.35, 0.35, (300, 3))
    r = rng.uniform(0.0, 0.01, 300)
    ab = sticks.ends - sticks.starts
    t = np.clip(np.einsum("mki,ki->mk", P[:, None] - sticks.starts[None], ab)
                / np.einsum("ki,ki->k", ab, ab), 0, 1)
    gap = (np.linalg.norm(P[:, None] - (sticks.starts[None] + t[..., None] * ab[None]), axis=2)
           - r[:, None] - sticks.radius_m)
    expected = (gap < 0.002).any(axis=0)
    assert 0 < expected.sum() < len(expected)
    np.testing.assert_array_equal(sticks_met_by(sticks, P, r, 0.002), expected)
    moved = sticks.moved([0.0, 0.0, 1.0])
    assert not sticks_met_by(moved, P, r, 0.002).any()


def test_a_bad_hidden_shinai_config_is_refused_naming_the_field():
    from shunjun_drake.errors import ConfigError
    from shunjun_drake.perception.hidden import hidden_shinai

    with pytest.raises(ConfigError, match="reach_m"):
        hidden_shinai(np.zeros((4, 4, 6)), [0, 0, 0.4], [0, 0, -1],
                      config=HiddenShinaiConfig(reach_m=-1.0))


@pytest.mark.slow
def test_a_bout_against_a_low_guard_makes_no_foul_on_its_unseen_shinai(tmp_path):
    """Closed loop: member 25 at its own placement holds its shinai out of the image; before
    the fan its three do strikes each met it with our wrist servo (6 fouls). Now every
    strike made is valid, and the do strikes are refused for their risk."""
    import shunjun_drake.cli as cli
    from shunjun_drake.calibration import save_calibration

    calibration = str(save_calibration(true_calibration("nominal"), tmp_path / "true.yaml"))
    out = tmp_path / "s.jsonl"
    assert cli.main(["sweep", "--opponents", "25", "--placements", "1",
                     "--placement-per-member", "--workers", "0",
                     "--calibration", calibration, "--out", str(out)]) == 0
    bout = [json.loads(line) for line in out.read_text().splitlines()][1]
    assert bout["error"] is None
    made = [s for s in bout["strikes"] if s["planned"]]
    assert len(made) >= 4 and all(s["result"] == "valid_hit" for s in made), bout["strikes"]
    refused = [s for s in bout["strikes"] if s["technique"] == "do" and not s["planned"]]
    assert refused and any("unseen shinai" in s["detail"] for s in refused), refused
