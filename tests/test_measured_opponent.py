"""Planning against the opponent as measured: the measured model (scene/measured.py), the
guard stance clear of it (planning/stance.py), tsuki thrusts aimed at another team's men
(planning/techniques.py thrust_axes) and the bout survey's obstacle pass (app/bout_survey.py)."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from shunjun_drake import scene
from shunjun_drake.app.bout_survey import (
    FOREARM_HALF_M,
    OCCLUDED_M,
    behind_kote,
    beside_targets_grown,
    without_targets,
)
from shunjun_drake.geometry import ObstacleBox
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import surveyed_aim, try_plan_strike
from shunjun_drake.planning.stance import (
    STANCE_CLEARANCE_M,
    STANCES,
    clear_stance,
    opponent_clearance,
    with_home,
)
from shunjun_drake.planning.strike import StrikeRequest, Unreachable
from shunjun_drake.planning.techniques import technique_spec, thrust_axes
from shunjun_drake.planning.waypoints import load_waypoints
from shunjun_drake.robot import CHUDAN_RAD, RobotParams
from shunjun_drake.scene.measured import UNSTRUCK_MARGIN_M, MeasuredTarget, measured_opponent
from shunjun_drake.scene.placement import target_centre_A
from shunjun_drake.scene.profile import OpponentProfile, TargetProfile
from tests.test_bout import true_calibration

#: The sweep's first random placement (distance +1.4 cm, sideways -2.3 cm, turned -13.8 deg).
PLACEMENT = scene.OpponentPlacement(0.5137, -0.0230, 0.0, -13.77)


def _measured(member: int, placement=PLACEMENT):
    """MeasuredTargets of a family member's true targets, and one seen box (its tsuba)."""
    truth = dataclasses.replace(placement, member=member)
    spec = scene.opponent_member(member)
    R_AO = (scene.X_WA.inverse() @ truth.X_WO()).rotation().matrix()
    targets = [MeasuredTarget(t.kind, "cylinder" if t.shape == "plate" else t.shape, t.radius_m,
                              t.length_m, tuple(target_centre_A(t.kind, truth)),
                              tuple(R_AO @ np.asarray(t.axis_O)))
               for t in spec.targets]
    tsuba = next(p for p in spec.parts if p.name == "tsuba")
    c = scene.X_WA.inverse() @ truth.X_WO() @ np.asarray(tsuba.xyz)
    box = ObstacleBox(np.asarray(c), np.eye(3), np.full(3, 0.02), 0.005, 40)
    return truth, targets, box


def test_the_measured_model_aims_at_the_measured_targets_and_keeps_clear_of_the_seen_boxes():
    truth, targets, box = _measured(3)
    fitted = scene.OpponentPlacement(0.50, 0.0, 0.0, 0.0)   # O: where the fit put it
    spec = measured_opponent(targets[:2], [box], fitted)     # the do not measured
    model = PlanningModel(RobotParams(), opponent=fitted, opponent_spec=spec)
    for t in targets[:2]:
        np.testing.assert_allclose(model.target_centre_O_to_A(t.kind), t.centre_A, atol=1e-9)
        assert model.shapes[t.kind].radius_m == pytest.approx(t.radius_m)
    # The kote's axis in A is the measured one (the perpendicular constraint uses it).
    np.testing.assert_allclose(model.target_axis_A("kote"), targets[1].axis_A, atol=1e-9)
    # The do was not measured: the shipped model's, at the fitted placement.
    np.testing.assert_allclose(model.target_centre_O_to_A("do"),
                               target_centre_A("do", fitted), atol=1e-9)
    assert model.shapes["do"].radius_m == pytest.approx(scene.DO_RADIUS_M)
    # The seen box is an obstacle: an arm posture inside it collides.
    names = {"::".join(n) for n in model.geometry_names.values()}
    assert "opponent::seen_0" in names and "opponent::tsuba" not in names


def test_each_measured_target_is_an_obstacle_with_a_margin_to_the_strikes_at_the_others():
    """The unstruck targets are measured no better than the seen boxes: a point 5 mm off
    the measured do's front is inside the do's obstacle twin (8 mm), which every arm
    geometry must keep clear of in the men's and kote's contexts and may pass in the do's."""
    truth, targets, box = _measured(3)
    spec = measured_opponent(targets, [box], truth)
    model = PlanningModel(RobotParams(), opponent=truth, opponent_spec=spec)
    do = next(t for t in targets if t.kind == "do")
    # The do's front, toward the arm's base (A's origin), 5 mm out.
    c = np.asarray(do.centre_A)
    toward = -c / np.linalg.norm(c)
    ctx = model.plant_context("men")
    query = model.plant.get_geometry_query_input_port().Eval(ctx)
    inspector = query.inspector()
    twin = model._margin_twin("do")
    assert twin is not None and model._margin_twin(None) is None
    X_WA = model.X_WA
    def distance(gid, p_A):
        p_W = X_WA @ p_A
        return next(d.distance for d in query.ComputeSignedDistanceToPoint(p_W, 1.0)
                    if d.id_G == gid)
    do_gid = model._geometry(scene.OPPONENT_MODEL_NAME, "do")
    s = 0.0                          # walk out to the do's surface along `toward`
    while distance(do_gid, c + s * toward) < 0:
        s += 0.0005
    p = c + (s + 0.005) * toward
    assert distance(do_gid, p) == pytest.approx(0.005, abs=6e-4)
    assert distance(twin, p) == pytest.approx(0.005 - UNSTRUCK_MARGIN_M, abs=6e-4)
    arm = sorted(model.arm_geometries)
    for key, filtered in (("men", False), ("kote", False), ("do", True),
                          (("follow_through", "do"), True),
                          (("follow_through", "do", "target"), True)):
        inspector = model.plant.get_geometry_query_input_port().Eval(
            model.plant_context(key)).inspector()
        assert all(inspector.CollisionFiltered(g, twin) == filtered for g in arm), key
    # The do itself is as measured (the strike at it aims at its surface).
    assert model.shapes["do"].radius_m == pytest.approx(do.radius_m)


def test_a_guard_that_rests_in_the_opponent_is_changed_to_one_clear_of_it():
    robot = RobotParams()
    waypoints = load_waypoints(robot=robot)
    # Member 3's do stands within our chudan's reach: the shaft rests 6 mm into it.
    model = PlanningModel(robot, opponent=dataclasses.replace(PLACEMENT, member=3))
    assert opponent_clearance(model, CHUDAN_RAD) < 0
    name, q, clearance = clear_stance(model, waypoints)
    assert name != waypoints.home and clearance >= 0.01
    assert opponent_clearance(model, q) == pytest.approx(clearance)
    assert np.all(q >= robot.lower) and np.all(q <= robot.upper)
    assert list(with_home(waypoints, q).home_posture) == pytest.approx(list(q))
    # The shipped opponent leaves chudan as it is.
    shipped = PlanningModel(robot, opponent=PLACEMENT)
    assert clear_stance(shipped, waypoints)[0] == waypoints.home


def test_a_guard_in_a_near_dos_reach_is_drawn_back_until_clear_and_strikes_from_there():
    """Member 29 at its own first placement in the sweep (45 cm away): our chudan's shaft
    rests 62 mm in its do as surveyed, and none of the stances before (the wrist raised
    up to 0.45 rad, the shoulder 0.2) was clear of its measured do; every strike of its
    bouts was refused. The wrist raised 0.6 rad is clear, and the men is struck from it."""
    from shunjun_drake.app.bout_survey import measured_model
    from shunjun_drake.app.match import camera_pose_from
    from shunjun_drake.calibration import apply_calibration
    from shunjun_drake.station.scenario import controller_robot

    survey, scenario = _surveyed(29, 0, per_member=True)
    cal = true_calibration(scenario.robot)
    robot = apply_calibration(controller_robot(scenario), cal)
    waypoints = load_waypoints(robot=robot)
    model = measured_model(robot, survey, camera_pose_from(cal))
    home = np.asarray(waypoints.home_posture, float)
    assert opponent_clearance(model, home) < -0.05
    for change in STANCES[:5]:
        q = home.copy()
        for j, dq in change:
            q[j] += dq
        assert opponent_clearance(model, q) < STANCE_CLEARANCE_M, change
    name, q, clearance = clear_stance(model, waypoints)
    assert name != waypoints.home and clearance >= STANCE_CLEARANCE_M
    plan = try_plan_strike(StrikeRequest("men", list(model.target_centre_O_to_A("men"))),
                           model=model, waypoints=with_home(waypoints, q))
    assert not isinstance(plan, Unreachable), plan.message
    np.testing.assert_allclose(plan.servo_angles(0.0), q, atol=1e-9)


def test_a_target_seen_near_the_surveyed_centre_is_aimed_at_the_survey():
    """A frame's target within survey_aim_m of the surveyed centre is aimed at the survey
    (steadier: our arm hides part of it in the bout's frames); farther off (the opponent
    moved), without a survey (the shipped model) or with the option off, as seen."""
    truth, targets, box = _measured(3)
    measured = PlanningModel(RobotParams(), opponent=truth,
                             opponent_spec=measured_opponent(targets, [box], truth))
    do = np.asarray(next(t for t in targets if t.kind == "do").centre_A)
    seen = StrikeRequest("do", list(do + [0.003, 0.0, -0.004]), "", 7)
    aimed = surveyed_aim(measured, seen, 0.01)
    np.testing.assert_allclose(aimed.target_A, do, atol=1e-9)
    assert aimed.request_id == 7 and aimed.technique == "do"
    # A tsuki's target is the men's.
    men = np.asarray(next(t for t in targets if t.kind == "men").centre_A)
    np.testing.assert_allclose(surveyed_aim(
        measured, StrikeRequest("tsuki", list(men + 0.002)), 0.01).target_A, men, atol=1e-9)
    far = StrikeRequest("do", list(do + [0.0, 0.0, -0.02]))
    assert surveyed_aim(measured, far, 0.01) is far
    assert surveyed_aim(measured, seen, 0.0) is seen
    shipped = PlanningModel(RobotParams(), opponent=truth)
    assert surveyed_aim(shipped, seen, 0.01) is seen


def test_a_tsuki_at_a_high_men_is_aimed_at_it():
    robot = RobotParams()
    truth = dataclasses.replace(PLACEMENT, member=11)     # men 27 cm above the shoulder
    men = target_centre_A("men", truth)
    spec = technique_spec("tsuki", "front")
    axes = thrust_axes(spec, men)
    # Of the fixed directions (all tilted down) only those within 45 deg of the line to
    # the men are tried; then the ones aimed at it, most of them rising to it.
    fixed = [a for a in axes if any(np.allclose(a, f) for f in spec.thrust_axes_A)]
    assert len(fixed) < len(spec.thrust_axes_A) and axes[:len(fixed)] == fixed
    d = men / np.linalg.norm(men)
    assert all(np.degrees(np.arccos(np.dot(a, d))) <= 45 for a in fixed)
    assert sum(a[1] < 0 for a in axes[len(fixed):]) >= 5
    model = PlanningModel(robot, opponent=truth)
    plan = try_plan_strike(StrikeRequest("tsuki", list(men), "", 1), model=model)
    assert not isinstance(plan, Unreachable), plan.message
    assert plan.figures["contact_from_tip_m"] <= 0.012
    # At the shipped men the fixed directions come first, as before.
    assert thrust_axes(spec, [0.0, -0.08, 0.405])[:len(spec.thrust_axes_A)] == list(
        spec.thrust_axes_A)


def test_the_survey_obstacle_pass_leaves_out_the_targets_and_keeps_look_alikes():
    cloud = np.full((4, 4, 6), np.nan, np.float32)
    cloud[0, 0] = [0.0, 0.0, 0.50, 220, 30, 30]      # on the men (red)
    cloud[0, 1] = [0.0, 0.06, 0.50, 220, 30, 30]     # 6 cm off it: a red look-alike
    cloud[1, 0] = [0.1, 0.0, 0.60, 40, 40, 200]      # at the do's end, inside its pad
    profile = OpponentProfile(targets={
        "men": TargetProfile("sphere", 0.04, position_C=[0.0, 0.0, 0.5]),
        "do": TargetProfile("cylinder", 0.05, 0.1, position_C=[0.1, 0.0, 0.66],
                            axis_C=[0.0, 0.0, 1.0])})
    out = without_targets(cloud, profile)
    assert np.isnan(out[0, 0, :3]).all() and np.isnan(out[1, 0, :3]).all()
    np.testing.assert_allclose(out[0, 1], [0.0, 0.06, 0.50, 128, 128, 128])
    # A box beside a target grows; one far from it does not.
    men = MeasuredTarget("men", "sphere", 0.04, 0.0, (0.0, 0.0, 0.5))
    near = ObstacleBox(np.array([0.0, 0.07, 0.5]), np.eye(3), np.full(3, 0.01), 0.005, 30)
    far = dataclasses.replace(near, centre=np.array([0.3, 0.0, 0.5]))
    grown = beside_targets_grown([near, far], [men])
    assert grown[0].half_extents[0] > near.half_extents[0]
    np.testing.assert_allclose(grown[1].half_extents, far.half_extents)
    # Seen from a camera, only where the target may hide it: away from the camera (+z)
    # and toward the men (-y); its faces toward the camera and away from the men stay.
    camera = np.array([0.0, 0.07, 0.0])          # its ray to the box along +z
    grown = beside_targets_grown([near, far], [men], camera)
    lo, hi = grown[0].corners().min(axis=0), grown[0].corners().max(axis=0)
    lo0, hi0 = near.corners().min(axis=0), near.corners().max(axis=0)
    np.testing.assert_allclose([lo[2], hi[1]], [lo0[2], hi0[1]], atol=1e-12)
    np.testing.assert_allclose([hi[2] - hi0[2], lo0[1] - lo[1]], [OCCLUDED_M, OCCLUDED_M],
                               atol=1e-12)
    np.testing.assert_allclose([lo[0], hi[0]], [lo0[0], hi0[0]], atol=1e-12)
    np.testing.assert_allclose(grown[1].half_extents, far.half_extents)


def test_the_survey_leaves_out_a_target_by_its_colour_not_other_parts_in_its_grown_shape():
    """Inside a target's grown shape only its colour and what lies next to it (its shaded
    rim) are its own: member 25's body beside its box do (within the box's corner radius)
    was left out as the do's and its do strikes went into it; member 2's tsuba beyond its
    kote, measured 60 mm long for 33, was left out as the kote's."""
    blue, grey, yellow, black = [40, 40, 200], [150, 150, 155], [230, 200, 20], [25, 25, 25]
    cloud = np.full((3, 4, 6), np.nan, np.float32)
    # A box do of half width 50 mm, its axis along y at x = 0, z = 0.6 (C).
    cloud[0, 0] = [0.0, 0.0, 0.55, *blue]       # its front face
    cloud[0, 1] = [0.05, 0.0, 0.55, *blue]      # its corner: beyond the half width
    cloud[0, 2] = [0.06, 0.0, 0.554, *grey]     # its shaded rim, 4 mm from the corner
    cloud[0, 3] = [-0.065, 0.0, 0.57, *grey]    # the body beside it, 76 mm from the axis
    # A kote along x at x = 0.3, measured 60 mm long; the tsuba 25 mm from its centre.
    cloud[1, 0] = [0.30, 0.0, 0.578, *yellow]   # the kote
    cloud[1, 1] = [0.325, 0.0, 0.585, *black]   # the tsuba (its points 25 mm off the kote's)
    profile = OpponentProfile(targets={
        "do": TargetProfile("box", 0.05, 0.15, position_C=[0.0, 0.0, 0.6],
                            axis_C=[0.0, 1.0, 0.0]),
        "kote": TargetProfile("cylinder", 0.022, 0.06, position_C=[0.3, 0.0, 0.6],
                              axis_C=[1.0, 0.0, 0.0])})
    out = without_targets(cloud, profile)
    gone = np.isnan(out[..., 0])
    assert gone[0, 0] and gone[0, 1] and gone[0, 2] and gone[1, 0]
    assert not gone[0, 3] and not gone[1, 1]
    np.testing.assert_allclose(out[0, 3], [-0.065, 0.0, 0.57, 128, 128, 128], atol=1e-6)


def test_the_box_behind_a_thick_kote_is_the_forearm_not_the_kote():
    """Member 5's kote (29 mm radius, 30 mm long) measured 27 mm x 23 mm: the box behind
    it was 27 mm either side of its axis (as thick as the kote, right behind it), and no
    shinai fitted on the kote between it and the tsuba's box. It is as thick as the
    family's thickest forearm, which every member's forearm fits in."""
    kote = MeasuredTarget("kote", "cylinder", 0.027, 0.023, (-0.137, -0.095, 0.376),
                          (0.0, 0.5, -0.866))
    (box,) = behind_kote([kote], np.array([0.0, -0.3, -0.1]))
    np.testing.assert_allclose(box.half_extents[:2], [FOREARM_HALF_M, FOREARM_HALF_M])
    # It starts at the kote's far end, along the axis away from the camera.
    a = np.array(kote.axis_A) / np.linalg.norm(kote.axis_A)
    np.testing.assert_allclose(box.centre, np.array(kote.centre_A) - (0.0115 + 0.02) * a,
                               atol=1e-12)
    for m in range(1, 50):
        forearm = next(p for p in scene.opponent_member(m).parts if p.name == "forearm")
        half = forearm.size[1] / 2 if forearm.kind == "box" else forearm.size[0]
        assert half <= FOREARM_HALF_M, m


def _surveyed(member: int, placement_seed: int, per_member: bool = False):
    """(survey, scenario) of a family member at the sweep's first placement of
    `placement_seed` (``per_member``: its own first placement, as the sweep's
    --placement-per-member draws), surveyed by the simulated camera with the true
    calibration."""
    import math

    from shunjun_drake.app.bout_survey import survey_look
    from shunjun_drake.app.match import CalibrationStep
    from shunjun_drake.app.sweep import SweepOptions, draw_placements, opponent_scenario
    from shunjun_drake.calibration import apply_calibration
    from shunjun_drake.station.scenario import controller_robot, load_scenario
    scenario = opponent_scenario(load_scenario("sim_camera"), member, draw_placements(
        SweepOptions(placements=1, placement_seed=placement_seed,
                     placement_per_member=per_member), member)[0])
    cal = true_calibration(scenario.robot)
    robot = apply_calibration(controller_robot(scenario), cal)
    return survey_look(scenario, CalibrationStep(cal, robot, 0, math.nan, math.nan, math.nan,
                                                 math.nan, 0.0, None)), scenario


def _covered(boxes, points) -> float:
    """The fraction of `points` (A) inside some box."""
    return float(np.mean(np.min([b.distance(points) for b in boxes], axis=0) <= 0.0))


@pytest.mark.slow
def test_the_surveyed_boxes_cover_the_parts_beside_a_box_do_and_beyond_a_short_kote():
    """Placement seed 1's first placement (50.1 cm, +4.5 cm sideways, -10.7 deg). Member 25's
    body (150 mm wide) stands out 22 mm either side of its box do (106 mm): its front face
    there was within the do's corner radius and left out as the do's, no box covered any
    of it (0 of 44 points on either side; now all 44 on the side the camera sees) and a do
    strike went into it. Member 2's tsuba beyond its 33 mm kote (measured 60 mm long) was
    left out as the kote's: 20 of 48 points round its rim were covered (now 42), and a
    kote strike slid into it."""
    survey, scenario = _surveyed(25, 1)
    X_AO = scene.X_WA.inverse() @ scenario.opponent.X_WO()
    spec = scene.opponent_member(25)
    body, do = (next(p for p in spec.parts if p.name == n) for n in ("body", "do"))
    dx, dy, dz = body.size
    zs = do.xyz[2] + np.linspace(-0.4, 0.4, 11) * do.size[2]
    sides = [[X_AO @ np.array([dx / 2, s * y, z])
              for y in np.linspace(do.size[1] / 2 + 0.004, dy / 2 - 0.002, 4) for z in zs]
             for s in (-1, 1)]
    assert max(_covered(survey.obstacles.boxes, np.array(side)) for side in sides) >= 0.95
    survey, scenario = _surveyed(2, 1)
    X_AO = scene.X_WA.inverse() @ scenario.opponent.X_WO()
    tsuba = next(p for p in scene.opponent_member(2).parts if p.name == "tsuba")
    X_OP = RigidTransform(RollPitchYaw(tsuba.rpy), tsuba.xyz)
    r, half = tsuba.size[0], tsuba.size[1] / 2
    rim = [X_AO @ (X_OP @ np.array([r * np.cos(a), r * np.sin(a), h]))
           for a in np.linspace(0, 2 * np.pi, 24, endpoint=False) for h in (-half, half)]
    assert _covered(survey.obstacles.boxes, np.array(rim)) >= 0.8
