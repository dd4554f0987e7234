"""Strike planner: IK, waypoints, timing, the planner system, strikes in the simulated station."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from shunjun_drake import scene
from shunjun_drake.errors import ConfigError, UnreachableTargetError
from shunjun_drake.hits import classify_strike
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import (InvalidTargetError, StrikePlanner, StrikeRequest,
                                            StrikeUnreachableError, Unreachable, plan_strike,
                                            try_plan_strike)
from shunjun_drake.planning.timing import (DrakeToppraParametrizer, ToppraParametrizer,
                                           bangbang_time, limit_report, make_path)
from shunjun_drake.planning.waypoints import load_waypoints
from shunjun_drake.robot import seed_measured
from shunjun_drake.station import Scenario, make_station


@pytest.fixture(scope="module")
def model():
    return PlanningModel(seed_measured(), opponent=scene.OpponentPlacement())


def target(model, technique):
    return model.target_centre_O_to_A("men" if technique == "tsuki" else technique)


def test_waypoints_load_and_validate():
    wp = load_waypoints(robot=seed_measured())
    from shunjun_drake.station import CHUDAN_RAD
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


@pytest.mark.parametrize("technique", ["men", "tsuki"])
def test_sim_strike_is_a_valid_hit(technique):
    outcome, plan, status = run_strike(technique)
    assert status.ok and status.plan is not None
    assert outcome.result == "valid_hit", outcome.message
    assert abs(outcome.first_hit_time_s - plan.contact_time_s) < 0.05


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
