"""Strike planner: IK, waypoints, timing, the planner system, strikes in the simulated station."""

import copy
import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake import scene
from shunjun_drake.errors import ConfigError, UnreachableTargetError
from shunjun_drake.hits import MAX_CONTACT_FORCE_N, classify_strike
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.broad_phase import path_pairs
from shunjun_drake.planning.certify import certify, deepest_penetration, limit_report
from shunjun_drake.planning.collision import PathCollisionError, check_collisions
from shunjun_drake.planning.ik import _verify
from shunjun_drake.planning.ik_problem import IkOptions, aimed_distance_m
from shunjun_drake.planning.kernels import corner_steps
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.path import (
    bangbang_time,
    make_path,
    rest_to_rest_bound,
    swing_path,
    swing_trajectory,
)
from shunjun_drake.planning.planner import _spec_variants, plan_strike, try_plan_strike
from shunjun_drake.planning.spline import HermiteSpline
from shunjun_drake.planning.strike import (
    InvalidTargetError,
    PlannerOptions,
    StrikeRequest,
    StrikeUnreachableError,
    Unreachable,
)
from shunjun_drake.planning.system import PlannerStatus, StrikePlanner
from shunjun_drake.planning.techniques import technique_spec
from shunjun_drake.planning.through import CRUISE_S
from shunjun_drake.planning.timing import DrakeToppraParametrizer, ToppraParametrizer
from shunjun_drake.planning.waypoints import load_waypoints
from shunjun_drake.robot import CHUDAN_RAD, seed_measured
from shunjun_drake.rules import TECHNIQUE_TARGET
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.scenario import Scenario


@pytest.fixture(scope="module")
def model():
    return PlanningModel(seed_measured(), opponent=scene.OpponentPlacement())


def target(model, technique):
    return model.target_centre_O_to_A("men" if technique == "tsuki" else technique)


def test_waypoints_load_and_validate():
    wp = load_waypoints(robot=seed_measured())
    np.testing.assert_allclose(wp.home_posture, CHUDAN_RAD)
    for tech in ("do", "kote"):
        for side in wp.sides(tech):
            for name, _ in wp.windups(tech, side):
                assert name != "windup_front" or side == "front"
    with pytest.raises(ConfigError, match="valid sides are"):
        wp.windups("men", "left")


def test_men_posture_hits_the_aim(model):
    plan = plan_strike(StrikeRequest("men", list(target(model, "men")), request_id=1), model=model)
    robot = model.robot
    q_true = plan.postures_servo[2] + robot.offsets
    p, R = forward_kinematics(q_true, robot.lengths3_m)
    C = target(model, "men")
    axis, wrist = R[5][:, 2], p[4]
    foot = wrist + ((C - wrist) @ axis) * axis
    aimed = 0.045 + robot.shinai_radius_m - 0.003
    assert abs(np.linalg.norm(C - foot) - aimed) <= 0.002
    from_tip = robot.wrist_to_tip_m - (C - wrist) @ axis
    assert 0.0 < from_tip < robot.valid_part_m
    assert plan.posture.min_clearance_m >= 0.003
    # Time to contact is within 5 % of the rest-to-rest bang-bang bound for the same postures.
    assert plan.figures["contact_vs_bangbang"] <= 1.05
    assert plan.contact_time_s <= plan.strike_time_s < plan.duration_s


@pytest.mark.parametrize("technique", ["men", "kote", "do", "tsuki"])
def test_swing_goes_no_deeper_than_the_aim(model, technique):
    """The valid part never goes into the target deeper than the aimed depth + 4 mm
    along the swing (a tsuki is a thrust: it does not sweep through the men first)."""
    plan = plan_strike(StrikeRequest(technique, list(target(model, technique)), request_id=1),
                       model=model)
    opts = PlannerOptions()
    limit = opts.ik.depth_m + opts.max_overshoot_m
    assert plan.figures["deepest_penetration_m"] <= limit
    approach = HermiteSpline.from_trajectory(plan.trajectory)

    class Approach:                      # the swing up to the strike posture
        def end_time(self):
            return plan.strike_time_s

        def vector_values(self, t):
            return approach.vector_values(t)

    depth, _ = deepest_penetration(model, Approach(), plan.posture, dt_s=2e-4)
    assert depth <= limit + 2e-4
    if technique == "tsuki":
        # Drawn back along the shinai before the thrust: over its last 50 mm the tip
        # keeps within 8 mm of the thrust line and the shinai its direction (2 deg).
        t = np.linspace(0.0, plan.strike_time_s, 2000)
        p, R = forward_kinematics(plan.trajectory.vector_values(t).T, model.robot.lengths3_m,
                                  model.robot.offsets)
        e = p[:, 5] - p[-1, 5]
        axis = R[-1, 5, :, 2]
        k = np.nonzero(np.linalg.norm(e, axis=1) > 0.05)[0][-1] + 1
        along = e[k:] @ axis
        assert np.linalg.norm(e[k:] - along[:, None] * axis, axis=1).max() < 0.008
        assert np.degrees(np.arccos(np.clip(R[k:, 5, :, 2] @ axis, -1, 1))).max() < 2.0
        assert plan.strike_time_s - t[k] > 0.05     # a thrust, not a blip
    # A swing deeper than allowed is refused.
    out = try_plan_strike(StrikeRequest(technique, list(target(model, technique)),
                                        request_id=1), model=model,
                          options=PlannerOptions(max_overshoot_m=-0.002))
    assert isinstance(out, Unreachable) and "mm into the" in out.message


def test_plan_within_limits_and_at_rest(model):
    plan = plan_strike(StrikeRequest("tsuki", list(target(model, "tsuki")), request_id=1),
                       model=model)
    r = model.robot
    rep = limit_report(plan.trajectory, r.lower, r.upper, r.velocity_limit,
                       r.acceleration_limit, dt_s=5e-4)
    assert rep.max_velocity_ratio <= 1.0 and rep.max_acceleration_ratio <= 1.0
    assert rep.position_margin_rad >= 0.0
    d1 = plan.trajectory.derivative(1)
    np.testing.assert_allclose(d1.value(0.0).ravel(), np.zeros(5), atol=1e-9)
    np.testing.assert_allclose(d1.value(plan.duration_s).ravel(), np.zeros(5), atol=1e-9)
    np.testing.assert_allclose(plan.trajectory.value(plan.duration_s).ravel(),
                               load_waypoints().home_posture, atol=1e-9)


def test_toppra_peers_agree(model):
    r = model.robot
    wp = load_waypoints()
    P = np.array([wp.home_posture, wp.posture("windup_front"), wp.posture("windup_right45")])
    path = make_path(P, r.velocity_limit, r.acceleration_limit)
    a = ToppraParametrizer().parametrize(path, r.velocity_limit, r.acceleration_limit)
    b = DrakeToppraParametrizer(model.plant).parametrize(path, r.velocity_limit,
                                                         r.acceleration_limit)
    assert abs(a.end_time() / b.end_time() - 1.0) < 0.1
    bb = sum(bangbang_time(q1 - q0, r.velocity_limit, r.acceleration_limit).max()
             for q0, q1 in zip(P[:-1], P[1:]))
    # Passing through the wind-up beats stopping there, but no joint outruns its speed limit.
    assert a.end_time() <= 1.05 * bb
    travel = np.abs(np.diff(P, axis=0)).sum(axis=0)
    assert a.end_time() >= (travel / r.velocity_limit).max()


def test_out_of_reach_is_typed(model):
    out = try_plan_strike(StrikeRequest("men", [0.0, -0.08, 0.9], request_id=1), model=model)
    assert isinstance(out, Unreachable)
    assert out.reason == "out_of_reach"
    assert "0.9" in out.message
    with pytest.raises(StrikeUnreachableError, match="cannot strike men"):
        plan_strike(StrikeRequest("men", [0.0, -0.08, 0.9], request_id=1), model=model)


@pytest.mark.parametrize("target_A, match", [
    ([math.nan, 0.0, 0.4], "finite"),
    ([0.0, 0.0, -0.3], "behind the robot"),
    ([0.0, 0.02, 0.05], "inside the robot"),
])
def test_bad_targets(model, target_A, match):
    with pytest.raises(InvalidTargetError, match=match):
        try_plan_strike(StrikeRequest("men", target_A, request_id=1), model=model)


def test_bad_technique_names_choices(model):
    with pytest.raises(ConfigError, match=r"valid techniques are \['do', 'kote', 'men', 'tsuki'\]"):
        try_plan_strike(StrikeRequest("kesa", [0.0, -0.08, 0.4], request_id=1), model=model)


def test_waypoint_outside_limits_is_refused(tmp_path):
    text = (load_waypoints.__globals__["WAYPOINTS_FILE"].read_text()
            .replace("chudan: [-1.3,", "chudan: [-2.9,"))
    path = tmp_path / "wp.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="shoulder_pitch = -2.9 rad is outside"):
        load_waypoints(path, robot=seed_measured())


def run_strike(technique, placement=None, *, margin_s=0.1):
    scenario = Scenario(true_robot="seed_measured", robot="seed_measured",
                        opponent=placement or scene.OpponentPlacement())
    model = PlanningModel(seed_measured(), opponent=scenario.opponent,
                          camera_pose=scenario.camera_pose)
    request = StrikeRequest(technique, list(target(model, technique)), request_id=1)
    plan = plan_strike(request, model=model)
    builder = DiagramBuilder()
    station = builder.AddSystem(make_station(scenario))
    dut = builder.AddSystem(StrikePlanner(model))
    src = builder.AddSystem(ConstantValueSource(AbstractValue.Make(request)))
    builder.Connect(src.get_output_port(), dut.GetInputPort("request"))
    builder.Connect(dut.GetOutputPort("position"), station.GetInputPort("position"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(plan.duration_s + margin_s)
    ctx = simulator.get_context()
    contacts = station.GetOutputPort("contacts").Eval(station.GetMyContextFromRoot(ctx))
    status = dut.GetOutputPort("plan_figures").Eval(dut.GetMyContextFromRoot(ctx))
    return classify_strike(contacts, technique), plan, status


def test_planner_has_no_direct_feedthrough(model):
    dut = StrikePlanner(model)
    for j in range(dut.num_output_ports()):
        assert not dut.HasDirectFeedthrough(0, j)


@pytest.mark.parametrize("technique", ["men", "kote", "do", "tsuki"])
def test_sim_strike_is_a_valid_hit(technique):
    outcome, plan, status = run_strike(technique)
    assert status.ok and status.plan is not None
    assert outcome.result == "valid_hit", outcome.message
    assert abs(outcome.first_hit_time_s - plan.contact_time_s) < 0.05
    # A strike, not a touch: the tip meets the target at the set speed (the plant's tip
    # speed at the first contact, within 10 %; a swing stopping at the strike posture
    # arrives at 1.1-1.3 m/s). A thrust along the shinai gets what the joints' speed
    # limits allow (~0.6 m/s), as planned. No contact is harder than the bound.
    first = outcome.contacts[0]
    setting = PlannerOptions().contact_speed_m_s
    expected = plan.figures["contact_speed_m_s"] if technique == "tsuki" else setting
    assert first.tip_speed_m_s == pytest.approx(expected, rel=0.1)
    assert max(c.peak_force_n for c in outcome.contacts) <= MAX_CONTACT_FORCE_N
    assert not any(c.broke for c in outcome.contacts)


def placements(n=20):
    rng = np.random.default_rng(0)
    return [scene.OpponentPlacement(distance_m=float(rng.uniform(0.47, 0.52)),
                                    lateral_m=float(rng.uniform(-0.03, 0.03)),
                                    height_m=float(rng.uniform(-0.02, 0.02)),
                                    yaw_deg=float(rng.uniform(-10, 10))) for _ in range(n)]


@pytest.mark.slow
@pytest.mark.parametrize("technique", ["men", "kote", "tsuki", "do"])
@pytest.mark.parametrize("placement", placements(), ids=lambda p: f"d{p.distance_m:.3f}")
def test_sim_strikes_over_placements(technique, placement):
    try:
        outcome, _, _ = run_strike(technique, placement)
    except UnreachableTargetError as e:
        pytest.fail(f"{technique} at {placement}: {e}")
    assert outcome.result == "valid_hit", outcome.message


def placement_for_target(technique, target_A, model):
    """The opponent placement (yaw 0) that puts technique's target centre at target_A."""
    name = "men" if technique == "tsuki" else technique
    p_O = scene.opponent_target_centres_O()[name]
    p_W = model.X_WA @ np.asarray(target_A, float)
    # X_WO = (yaw pi, [d, l, h]): p_W = (d - x_O, l - y_O, h + z_O).
    return scene.OpponentPlacement(distance_m=float(p_W[0] + p_O[0]),
                                   lateral_m=float(p_W[1] + p_O[1]),
                                   height_m=float(p_W[2] - p_O[2]))


@pytest.mark.parametrize("technique", ["men", "kote", "do", "tsuki"])
def test_reachable_targets_from_sampled_postures_all_plan(model, technique):
    """Targets made by FK from valid strike postures (cones, clearance, limits) all plan."""
    wp = load_waypoints()
    robot = model.robot
    side = wp.sides(technique)[0]
    spec = technique_spec(technique, side)
    seed = wp.seed(technique, side)
    rng = np.random.default_rng(7)
    opts = IkOptions()
    d = aimed_distance_m(model, spec, opts)
    tried, planned = 0, 0
    while planned < 3 and tried < 40:
        tried += 1
        q_servo = seed + rng.uniform(-0.06, 0.06, 5)
        q_true = model.to_true(q_servo)
        p, R = forward_kinematics(q_true, robot.lengths3_m)
        axis, wrist, swing = R[5][:, 2], p[4], -R[5][:, 1]
        if spec.contact == "tip":
            C = p[5] + d * axis
        else:
            s_along = robot.wrist_to_tip_m - rng.uniform(0.025, 0.07)
            C = wrist + s_along * axis - d * swing     # the normal points target -> shinai
        other = PlanningModel(robot, opponent=placement_for_target(technique, C, model))
        ok, _, _ = _verify(other, spec, C, q_true, opts)
        cone_ok = (np.degrees(np.arccos(np.clip(axis @ np.asarray(spec.axis_A), -1, 1)))
                   < spec.axis_cone_deg - 5)
        if spec.contact != "tip":
            cone_ok &= (np.degrees(np.arccos(np.clip(swing @ np.asarray(spec.normal_A), -1, 1)))
                        < spec.normal_cone_deg - 5)
        if not (ok and cone_ok):
            continue                      # not a valid strike posture: sample again
        plan = plan_strike(StrikeRequest(technique, list(C), side, request_id=1), model=other)
        assert plan.posture.contact_error_m <= 0.002
        # Time to contact within 1.05x the rest-to-rest bound, plus the cruise into the
        # target at the contact speed; the touch at rest within 1.05x.
        bound = plan.figures["bangbang_s"]
        assert plan.contact_time_s <= 1.05 * bound + CRUISE_S
        assert plan.figures["timing"] == "toppra"
        touch = plan_strike(StrikeRequest(technique, list(C), side, request_id=1), model=other,
                            options=PlannerOptions(contact_speed_m_s=0.0))
        assert touch.figures["contact_vs_bangbang"] <= 1.05
        planned += 1
    assert planned == 3, f"only {planned} valid postures sampled in {tried} tries"


@pytest.mark.parametrize("target_A", [[0.0, -0.08, 0.9], [0.45, 0.3, 0.45], [-0.5, -0.4, 0.5],
                                      [0.0, 0.62, 0.1]])
def test_targets_beyond_reach_are_typed_unreachable(model, target_A):
    assert np.linalg.norm(target_A) > model.robot.reach_m
    for technique in ("men", "do"):
        out = try_plan_strike(StrikeRequest(technique, target_A, request_id=1), model=model)
        assert isinstance(out, Unreachable), f"{technique} planned to {target_A}"
        assert out.reason == "out_of_reach"


def test_unknown_side_names_choices(model):
    with pytest.raises(ConfigError, match=r"valid sides are \['right', 'left'\]"):
        try_plan_strike(StrikeRequest("do", [0.0, 0.1, 0.35], "front", request_id=1),
                        model=model)


def test_infeasible_limits_are_refused():
    r = seed_measured()
    wp = load_waypoints()
    P = np.array([wp.home_posture, wp.posture("windup_front")])
    traj = PiecewisePolynomial.FirstOrderHold([0.0, 0.01], P.T)
    with pytest.raises(UnreachableTargetError, match="exceeds its limits"):
        certify(traj, r.lower, r.upper, r.velocity_limit, r.acceleration_limit)
    bad = P.copy()
    bad[1, 0] = r.upper[0] + 0.2
    with pytest.raises(ValueError, match="leaves the joint limits"):
        certify(PiecewisePolynomial.FirstOrderHold([0.0, 5.0], bad.T), r.lower, r.upper,
                r.velocity_limit, r.acceleration_limit)


def test_toppra_on_the_synchronized_path_reaches_the_bound():
    """toppra (the default) on the synchronised bang-bang geometry times the swing within
    2 % of that geometry's exact bang-bang timing (and 5 % of the rest-to-rest bound),
    and a dense check finds every limit kept."""
    r = seed_measured()
    wp = load_waypoints()
    P = np.array([wp.home_posture, wp.posture("windup_right45"), wp.posture("windup_left45")])
    v, a = r.velocity_limit, r.acceleration_limit
    path = swing_path(P, v, a, geometry="synchronized")
    traj, rep = certify(ToppraParametrizer().parametrize(path, v, a), r.lower, r.upper, v, a)
    exact = swing_trajectory(P, v, a).end_time()     # the same geometry's own exact timing
    # TOPP-RA's grid costs ~1.4 % with points beside the kinks (~5 % without them)
    assert traj.end_time() <= 1.02 * exact
    assert traj.end_time() <= 1.05 * rest_to_rest_bound(P, v, a)
    fine = limit_report(traj, r.lower, r.upper, v, a, 1e-4)
    assert fine.max_velocity_ratio <= 1.0 + 1e-6 and fine.max_acceleration_ratio <= 1.0 + 1e-6
    np.testing.assert_allclose(traj.value(traj.end_time()).ravel(), P[-1], atol=1e-9)
    np.testing.assert_allclose(traj.derivative(1).value(traj.end_time()).ravel(), np.zeros(5),
                               atol=1e-9)


def test_plans_are_timed_by_toppra(model):
    plan = plan_strike(StrikeRequest("do", list(target(model, "do")), request_id=1), model=model)
    assert plan.figures["timing"] == "toppra"
    assert plan.figures["contact_vs_bangbang"] <= 1.05
    drake = plan_strike(StrikeRequest("men", list(target(model, "men")), request_id=1),
                        model=model, parametrizer=DrakeToppraParametrizer(model.plant))
    assert drake.figures["timing"] == "drake_toppra"
    assert drake.figures["contact_vs_bangbang"] <= 1.05


def test_swing_is_exactly_bangbang_and_within_limits():
    r = seed_measured()
    wp = load_waypoints()
    P = np.array([wp.home_posture, wp.posture("windup_right45"), wp.posture("windup_left45")])
    traj = swing_trajectory(P, r.velocity_limit, r.acceleration_limit, straight_last=False)
    np.testing.assert_allclose(traj.end_time(),
                               rest_to_rest_bound(P, r.velocity_limit, r.acceleration_limit),
                               rtol=1e-9)
    rep = limit_report(traj, r.lower, r.upper, r.velocity_limit, r.acceleration_limit, 1e-4)
    assert rep.max_velocity_ratio <= 1 + 1e-9 and rep.max_acceleration_ratio <= 1 + 1e-9
    np.testing.assert_allclose(traj.value(traj.end_time()).ravel(), P[-1], atol=1e-12)


def until(spline: HermiteSpline, t_end: float) -> HermiteSpline:
    """The part of spline up to its knot at t_end."""
    k = int(np.argmin(np.abs(spline.t - t_end)))
    assert abs(spline.t[k] - t_end) < 1e-9
    return HermiteSpline(spline.t[:k + 1], spline.q[:k + 1], spline.qd[:k + 1])


@pytest.mark.parametrize("technique", ["men", "kote", "do", "tsuki"])
def test_path_check_agrees_with_dense_scene_graph_queries(model, technique):
    """The FK-bounded coarse/fine path check passes only paths that a SceneGraph query at
    every millisecond finds clear, and refuses the same path once the target counts as
    an obstacle (the strike touches it)."""
    plan = plan_strike(StrikeRequest(technique, list(target(model, technique)), request_id=1),
                       model=model)
    name = TECHNIQUE_TARGET[technique]
    # The swing up to the strike posture (past it, the follow-through presses the target).
    true = until(HermiteSpline.from_trajectory(plan.trajectory), plan.strike_time_s).offset(
        model.robot.offsets)
    t = np.append(np.arange(0.0, plan.strike_time_s, 1e-3), plan.strike_time_s)
    dense = min(model.min_distance(q, name, 0.05)[0] for q in true.vector_values(t).T)
    assert dense >= 0.001 - 1e-6
    queries, closest, _ = check_collisions(model, true, name, clearance_m=0.001)
    assert queries < len(t) / 4            # far fewer queries than samples
    assert closest >= dense - 1e-9         # it never saw a pair nearer than the truth
    with pytest.raises(PathCollisionError, match="refused"):
        check_collisions(model, true, None, clearance_m=0.001)


def test_path_check_bounds_are_conservative(model, rng):
    """The path check's bounds never claim more than is true: no point of an arm
    geometry moves farther between samples than its corner bound (points drawn inside
    each geometry's bounding box, compared with SceneGraph's poses), the
    bounding-volume distance of every watched pair is at most SceneGraph's distance,
    and the pairs it does not watch stay apart over the whole shoulder range and at
    random postures."""
    index, body, _, _ = model.geometry_spheres()
    corners = model.geometry_corners()
    gids = sorted(index, key=index.get)
    ctx = model.plant_context("men")
    port = model.plant.get_geometry_query_input_port()
    X_AW = model.X_WA.inverse()
    entries = model.arm_self_entries()
    watched = path_pairs(model, "men", entries)
    q0 = rng.uniform(model.lower_true, model.upper_true, size=(40, 5))
    q = np.concatenate([q0, q0 + rng.normal(0.0, 0.05, size=q0.shape)])
    q = np.clip(q, model.lower_true, model.upper_true)
    p, R = forward_kinematics(q, model.robot.link_lengths_m)
    steps = corner_steps(p, R, body.astype(np.int64), corners,
                         np.array([a for a, _ in entries], dtype=np.int64),
                         np.array([g for _, g in entries], dtype=np.int64))
    poses = []
    for qk in q:
        model.plant.SetPositions(ctx, qk)
        poses.append([X_AW @ port.Eval(ctx).GetPoseInWorld(g) for g in gids])
    # Points inside each geometry, in the geometry's frame (inside its bounding box).
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    checked = 0
    for k in range(len(q0)):
        m = k + len(q0)                        # the sample after k in a two-sample path
        st = corner_steps(p[[k, m]], R[[k, m]], body.astype(np.int64), corners,
                          np.zeros(0, np.int64), np.zeros(0, np.int64))[0]
        for g in range(len(gids)):
            # random points in the box, expressed in the body frame (FK), mapped by FK
            x = rng.uniform(lo[g], hi[g], size=(20, 3))
            a = p[k, body[g]] + x @ R[k, body[g] + 1].T
            b = p[m, body[g]] + x @ R[m, body[g] + 1].T
            assert np.linalg.norm(b - a, axis=1).max() <= st[g] + 1e-12
            checked += 1
        # lower bounds against the SceneGraph distances of the same pairs
        lb = watched.lower_bounds(p[k], R[k])
        model.plant.SetPositions(ctx, q[k])
        query = port.Eval(ctx)
        for bound, ids in zip(lb, watched.ids):
            d = query.ComputeSignedDistancePairClosestPoints(*ids).distance
            # (a penetration's depth is not bounded, only that there is one)
            assert max(bound, 0.0) <= max(d, 0.0) + 1e-9, model.pair_names(ids)
    assert checked == len(q0) * len(gids)
    safe = model.never_near_pairs()
    assert safe and not any(ids in safe or ids[::-1] in safe for ids in watched.ids)
    sweep = np.repeat(q[:1], 301, axis=0)
    sweep[:, 0] = np.linspace(model.lower_true[0], model.upper_true[0], 301)
    for qk in np.concatenate([sweep, rng.uniform(model.lower_true, model.upper_true,
                                                 size=(300, 5))]):
        model.plant.SetPositions(ctx, qk)
        query = port.Eval(ctx)
        for ids in safe:
            assert query.ComputeSignedDistancePairClosestPoints(*ids).distance >= 0.01
    # The corners are where the SceneGraph puts the geometry: its box's corners in A.
    inspector = model.scene_graph.model_inspector()
    for g, gid in enumerate(gids):
        shape = inspector.GetShape(gid)
        if isinstance(shape, Box):
            half = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
            signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
            sg = np.array([poses[3][g] @ (s * (half + 1e-4)) for s in signs])
            fk = p[3, body[g]] + corners[g] @ R[3, body[g] + 1].T
            np.testing.assert_allclose(fk, sg, atol=1e-9)
    assert steps.shape == (len(q) - 1, len(gids) + len(entries))


def test_a_thrust_tries_the_last_thrust_direction_first(model):
    """After a tsuki, the next one starts with the thrust direction nearest the last
    strike's shinai direction (the neighbouring target is most often struck the same
    way), and plans a valid thrust along it."""
    first = plan_strike(StrikeRequest("tsuki", list(target(model, "tsuki")), request_id=1),
                        model=model)
    axis = np.asarray(first.figures["thrust_axis_A"])
    order = _spec_variants("tsuki", first.side, first.postures_servo[-1], model)
    assert np.allclose(order[0].axis_A, axis)
    default = _spec_variants("tsuki", first.side)
    assert sorted(map(tuple, (s.axis_A for s in order))) == sorted(
        map(tuple, (s.axis_A for s in default)))
    again = plan_strike(StrikeRequest("tsuki", list(target(model, "tsuki")), request_id=2),
                        model=model, previous={("tsuki", first.side): first.postures_servo[-1]})
    assert np.allclose(again.figures["thrust_axis_A"], axis)


def test_planner_waits_for_a_request(model):
    """request_id 0 (a StrikeRequest's default, the StrikeSelector's "nothing yet") plans
    nothing: the arm stays home and the planner is not busy."""
    builder = DiagramBuilder()
    planner = builder.AddSystem(StrikePlanner(model, warm=False))
    src = builder.AddSystem(ConstantValueSource(AbstractValue.Make(StrikeRequest())))
    builder.Connect(src.get_output_port(), planner.GetInputPort("request"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.5)
    ctx = planner.GetMyContextFromRoot(sim.get_context())
    assert planner.GetOutputPort("busy").Eval(ctx)[0] == 0.0
    np.testing.assert_array_equal(planner.GetOutputPort("position").Eval(ctx),
                                  load_waypoints().home_posture)
    assert planner.GetOutputPort("plan_figures").Eval(ctx).request_id == -1


def test_planner_state_copies_share_the_plan(model):
    """Drake copies the planner's state at every update: the (immutable) plan is shared,
    the warm-start table is not."""
    plan = plan_strike(StrikeRequest("men", list(target(model, "men")), request_id=1),
                       model=model)
    status = PlannerStatus(1, True, "planned", plan, None, 0.0,
                           {("men", "front"): plan.postures_servo[-1]})
    twin = copy.deepcopy(status)
    assert twin.plan is plan and twin == status
    twin.previous[("men", "front")] = None
    assert status.previous[("men", "front")] is not None
