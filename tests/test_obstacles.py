"""Obstacles from the camera: the opponent's non-target parts as boxes, mapped into A, and
the planner keeping its swings clear of what it saw rather than of what it assumed."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator

from shunjun_drake import scene
from shunjun_drake.app.bout import BoutOptions, make_bout, play_bout
from shunjun_drake.app.match import LOOK_RAD, CalibrationStep, camera_pose_from, fit_opponent, look
from shunjun_drake.calibration import CameraToArm, apply_calibration, obstacles_to_arm
from shunjun_drake.camera.config import Distractor, SimCamera
from shunjun_drake.errors import ConfigError
from shunjun_drake.geometry import ObstacleBox, ObstacleSet
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.perception import (
    DetectorConfig,
    ObstacleConfig,
    detect_targets,
    find_obstacles,
)
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import try_plan_strike
from shunjun_drake.planning.seen import unexplained_boxes
from shunjun_drake.planning.strike import PlannerOptions, StrikeRequest, Unreachable
from shunjun_drake.planning.system import StrikePlanner
from shunjun_drake.robot import CHUDAN_RAD, resolve_robot
from shunjun_drake.rules import MatchRules
from shunjun_drake.scene.opponent import OpponentPlacement, opponent_parts
from shunjun_drake.station.camera import make_camera_scene
from shunjun_drake.station.scenario import Scenario, load_scenario
from tests.test_bout import true_calibration

RAISED_RAD = [-2.4, 0.0, 0.6, 0.0, 0.0]


def render_cloud(scenario, position_rad):
    diagram, _ = make_camera_scene(scenario, position_rad=position_rad)
    ctx = diagram.CreateDefaultContext()
    Simulator(diagram, ctx).Initialize()
    return (diagram.GetOutputPort("camera_frame").Eval(ctx).point_cloud_C,
            diagram.GetOutputPort("X_WC").Eval(ctx))


def part_distance(part, p_O: np.ndarray) -> np.ndarray:
    """Distance [m] of points (N, 3) in O from an opponent part's solid (0 inside)."""
    X = RigidTransform(RollPitchYaw(part.rpy), part.xyz).inverse()
    q = (X.rotation().matrix() @ np.atleast_2d(p_O).T).T + X.translation()
    if part.kind == "sphere":
        return np.maximum(np.linalg.norm(q, axis=1) - part.size[0], 0.0)
    if part.kind == "box":
        return np.linalg.norm(np.maximum(np.abs(q) - np.array(part.size) / 2, 0.0), axis=1)
    r, length = part.size
    return np.hypot(np.maximum(np.linalg.norm(q[:, :2], axis=1) - r, 0.0),
                    np.maximum(np.abs(q[:, 2]) - length / 2, 0.0))


def test_the_opponents_parts_are_found_as_boxes_where_they_are():
    """The opponent raised 10 cm shows its shinai, tsuba, body, neck and post (its
    forearm hides behind the kote): each part's centre lies in a box, each box's centre
    on a part (none is a phantom, none is a target), every box within a few cm."""
    placement = OpponentPlacement(height_m=0.1)
    sc = Scenario(camera=SimCamera(), opponent=placement, random_seed=3)
    cloud, X_WC = render_cloud(sc, RAISED_RAD)
    targets = detect_targets(cloud)
    assert sorted(t.kind for t in targets) == ["do", "kote", "men"]
    found = find_obstacles(cloud, targets)
    assert found.measured and found.frame == "C"
    # Into O through the truth (measured = S * true).
    X_OC = placement.X_WO().inverse() @ X_WC
    scale = np.asarray(sc.camera_pose.scale, float)
    boxes = [ObstacleBox(*(lambda b: (b.centre, b.axes, b.half_extents))(
        b.mapped(np.diag(1 / scale), np.zeros(3)).mapped(X_OC.rotation().matrix(),
                                                          X_OC.translation())),
        b.margin_m, b.point_count) for b in found.boxes]
    parts = {p.name: p for p in opponent_parts()}
    for name in ("shinai", "tsuba", "body", "neck", "post"):
        # The camera sees a part's front: its centre is within half its thickness of
        # the box (a few cm for the body, 1 cm for the shinai), plus 5 mm.
        part = parts[name]
        half = min(part.size) / 2 if part.kind == "box" else min(part.size[0], part.size[1] / 2)
        gap = min(float(b.distance(np.array(part.xyz))) for b in boxes)
        assert gap < half + 0.005, f"{name}'s centre is {gap * 1e3:.0f} mm from every box"
    for b in boxes:
        on = {n: float(part_distance(p, b.centre)[0]) for n, p in parts.items()}
        nearest = min(on, key=on.get)
        assert nearest not in ("men", "kote", "do"), (nearest, b)
        assert on[nearest] < 0.02, (nearest, on[nearest])
        assert np.all(b.half_extents < 0.15)                 # no box swallows the opponent
        assert 0.003 < b.margin_m < 0.02


def test_what_self_removal_leaves_of_our_arm_is_no_obstacle():
    """In chudan our arm is in view. Self-removal capsules too thin for it (1.5 cm links,
    no margin) leave its edges behind: those clusters hug the capsules and are dropped,
    so the boxes are the opponent's alone, as with the default capsules."""
    scenario = load_scenario("diagrams/sim_camera.yaml")
    cal = true_calibration(scenario.robot)
    robot = apply_calibration(resolve_robot(scenario.robot), cal)
    T = cal.transform()
    X_AC = RigidTransform(RotationMatrix(T.R.T), T.camera_position_A())
    cloud, _ = render_cloud(scenario, CHUDAN_RAD)

    def boxes(detector, obstacle_config=None):
        targets = detect_targets(cloud, detector, robot=robot, q=CHUDAN_RAD, X_AC=X_AC)
        return find_obstacles(cloud, targets, detector, obstacle_config, robot=robot,
                              q=CHUDAN_RAD, X_AC=X_AC)

    thin = DetectorConfig(arm_radius_m=0.015, shinai_radius_m=0.008, self_margin_m=0.0)
    reference = boxes(DetectorConfig())
    kept = boxes(thin)
    assert kept.figures["own_arm_clusters"] >= 1
    assert sorted(b.point_count for b in kept.boxes) == sorted(
        b.point_count for b in reference.boxes)
    leftovers = boxes(thin, ObstacleConfig(self_adjacent_m=0.0))
    assert len(leftovers.boxes) > len(reference.boxes)


def test_a_box_maps_into_a_box_enclosing_its_image():
    rng = np.random.default_rng(0)
    box = ObstacleBox(np.array([0.1, 0.2, 0.5]), RotationMatrix(RollPitchYaw(0.3, -0.2, 1.0))
                      .matrix(), np.array([0.05, 0.02, 0.01]), 0.004, 100)
    M = np.diag([1.0, 1.005, 0.998]) @ RotationMatrix(RollPitchYaw(0.1, 0.2, -0.4)).matrix()
    b = np.array([0.13, 0.16, 0.17])
    image = box.mapped(M, b)
    np.testing.assert_allclose(image.axes.T @ image.axes, np.eye(3), atol=1e-12)
    assert np.all(image.distance(box.corners() @ M.T + b) < 1e-12)
    inside = box.centre + (rng.uniform(-1, 1, (200, 3)) * box.half_extents) @ box.axes.T
    assert np.all(image.distance(inside @ M.T + b) < 1e-12)
    assert image.half_extents.sum() < 1.1 * box.half_extents.sum()      # and it is tight
    with pytest.raises(ValueError, match="frame"):
        obstacles_to_arm(ObstacleSet(frame="A"), true_calibration("seed_ruler").transform())


def test_camera_to_arm_passes_obstacles_on_and_says_when_there_are_none():
    cal = true_calibration("seed_ruler")
    system = CameraToArm(cal)
    ctx = system.CreateDefaultContext()
    out = system.GetOutputPort("obstacles_A").Eval(ctx)
    assert out.frame == "A" and not out.measured           # unconnected: fall back
    T = cal.transform()
    box = ObstacleBox(np.array([0.0, 0.1, 0.6]), np.eye(3), np.full(3, 0.02), 0.0, 50)
    system.GetInputPort("obstacles_C").FixValue(ctx, ObstacleSet((box,), "C", 1.0, True))
    out = system.GetOutputPort("obstacles_A").Eval(ctx)
    assert out.measured and out.frame == "A" and out.time_s == 1.0
    np.testing.assert_allclose(out.boxes[0].centre, T.to_arm(box.centre), atol=1e-12)


BAR = Distractor(name="bar", kind="cylinder", size=[0.01, 0.3], frame="O", xyz_m=[0.2, 0.0, 0.5],
                 rpy_deg=[90, 0, 0], rgba=[0.55, 0.55, 0.57, 1.0])


def shinai_gap_to_bar(plan, robot, X_OA) -> float:
    """Closest the planned swing's shinai axis comes to the bar's axis, less the bar's
    radius [m] (the bar lies along O's y at x 0.2, z 0.5)."""
    t = np.linspace(0.0, plan.trajectory.end_time(), 600)
    q = plan.trajectory.vector_values(t).T
    p, _ = forward_kinematics(q, robot.lengths3_m, robot.offsets)
    s = np.linspace(0.0, 1.0, 60)
    pts = p[:, 4, None, :] + s[None, :, None] * (p[:, 5] - p[:, 4])[:, None, :]
    pts_O = pts @ X_OA.rotation().matrix().T + X_OA.translation()
    along = np.abs(pts_O[..., 1]) <= 0.15
    gap = np.hypot(pts_O[..., 0] - 0.2, pts_O[..., 2] - 0.5) - 0.01
    return float(np.where(along, gap, np.inf).min())


def test_a_swing_through_a_seen_bar_is_refused_that_the_model_alone_accepts():
    """A grey bar the shipped opponent model does not have, across the men strike's way
    down: planned in the model alone the men strike goes through it; with the
    obstacles the camera saw (through the calibration) it is refused, whether the
    boxes are added to the model or replace its opponent parts."""
    scenario = load_scenario("diagrams/sim_camera.yaml")
    cal = true_calibration(scenario.robot)
    robot = apply_calibration(resolve_robot(scenario.robot), cal)
    seen = look(scenario, CalibrationStep(cal, robot, 0, 0, 0, 0, 0, 0, None))
    model = PlanningModel(robot, opponent=fit_opponent(seen.targets_A),
                          camera_pose=camera_pose_from(cal))
    X_OA = scenario.opponent.X_WO().inverse() @ scene.X_WA
    request = StrikeRequest("men", [float(v) for v in seen.targets_A["men"].position_A], "", 1)

    fallback = try_plan_strike(request, model=model)
    assert not isinstance(fallback, Unreachable)
    assert shinai_gap_to_bar(fallback, robot, X_OA) < 0.0      # through the bar
    assert fallback.figures["obstacles"] == "model"

    with_bar = dataclasses.replace(scenario, camera=dataclasses.replace(scenario.camera,
                                                                        distractors=[BAR]))
    cloud, _ = render_cloud(with_bar, LOOK_RAD)
    T = cal.transform()
    X_AC = RigidTransform(RotationMatrix(T.R.T), T.camera_position_A())
    targets = detect_targets(cloud, robot=robot, q=LOOK_RAD, X_AC=X_AC)
    obstacles = obstacles_to_arm(find_obstacles(cloud, targets, robot=robot, q=LOOK_RAD,
                                                X_AC=X_AC), T)
    # The bar is the one box the fitted model does not explain ("add": checked besides
    # the model); "replace" checks every box instead of the model's opponent parts.
    assert len(unexplained_boxes(model, obstacles)) == 1
    for policy in ("add", "replace"):
        options = PlannerOptions(seen_obstacles=policy)
        out = try_plan_strike(request, model=model, obstacles=obstacles, options=options)
        if isinstance(out, Unreachable):
            assert out.reason == "collision" and "seen obstacle" in out.message, out.message
        else:                                    # re-planned around it
            assert shinai_gap_to_bar(out, robot, X_OA) > 0.0
            assert out.figures["obstacles"] == policy
    # Without the bar the same camera lets the men strike through (the body, neck and
    # tsuba it sees are the model's, and clear of it): the refusal is the bar's.
    cloud, _ = render_cloud(scenario, LOOK_RAD)
    targets = detect_targets(cloud, robot=robot, q=LOOK_RAD, X_AC=X_AC)
    plain = obstacles_to_arm(find_obstacles(cloud, targets, robot=robot, q=LOOK_RAD, X_AC=X_AC),
                             T)
    assert len(plain.boxes) == len(obstacles.boxes) - 1 and not unexplained_boxes(model, plain)
    for policy in ("add", "replace"):
        ok = try_plan_strike(request, model=model, obstacles=plain,
                             options=PlannerOptions(seen_obstacles=policy))
        assert not isinstance(ok, Unreachable), ok.message
        assert ok.figures["obstacles"] == policy and ok.figures["seen_clearance_m"] > 0.001
    # The StrikePlanner plans each request with the newest set on its obstacles_A port.
    planner = StrikePlanner(model, warm=False)
    simulator = Simulator(planner)
    ctx = simulator.get_mutable_context()
    for seen_now, planned in ((obstacles, False), (plain, True)):
        planner.GetInputPort("request").FixValue(ctx, request)
        planner.GetInputPort("obstacles_A").FixValue(ctx, seen_now)
        simulator.AdvanceTo(ctx.get_time() + 0.015)
        status = planner.GetOutputPort("plan_figures").Eval(ctx)
        assert status.request_id == request.request_id and status.ok is planned, status.message
        assert ("seen obstacle" in status.message) is not planned
        request = dataclasses.replace(request, request_id=request.request_id + 1)


@pytest.mark.slow
def test_a_bout_refuses_the_men_through_a_bar_its_camera_sees():
    """The whole robot (make_bout: detector obstacles_C -> CameraToArm -> planner) facing
    the bar: each frame's obstacles reach the planner, which refuses every men strike
    through it; with the model alone (seen_obstacles=False) the men is planned (the bar
    is drawn, not solid: the strike lands)."""
    scenario = load_scenario("diagrams/sim_camera.yaml")
    cal = true_calibration(scenario.robot)
    robot = apply_calibration(resolve_robot(scenario.robot), cal)
    seen = look(scenario, CalibrationStep(cal, robot, 0, 0, 0, 0, 0, 0, None))
    model = PlanningModel(robot, opponent=fit_opponent(seen.targets_A),
                          camera_pose=camera_pose_from(cal))
    with_bar = dataclasses.replace(scenario, camera=dataclasses.replace(scenario.camera,
                                                                        distractors=[BAR]))
    results = {}
    for seen_obstacles in (True, False):
        options = BoutOptions(duration_s=4.0, seen_obstacles=seen_obstacles)
        bout = make_bout(with_bar, cal, robot, model, rules=MatchRules(techniques=["men"]),
                         options=options)
        results[seen_obstacles] = play_bout(bout, options).strikes
    refused = results[True]
    assert refused and all(not s.planned and "seen obstacle" in s.message for s in refused)
    assert [s.planned for s in results[False]] == [True]
    assert results[False][0].outcome.result == "valid_hit"


def test_obstacle_config_is_checked():
    with pytest.raises(ConfigError, match="margin_m"):
        ObstacleConfig(margin_m=-1.0).validate()
    with pytest.raises(ConfigError, match="seen_obstacles"):
        try_plan_strike(StrikeRequest(), model=None, options=PlannerOptions(seen_obstacles="x"))
