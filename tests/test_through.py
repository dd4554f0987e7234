"""A strike through the target: contact at a set tip speed, the follow-through within the
penetration bound, the impact measured in simulation, the servo limits it is planned with."""

import dataclasses

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from shunjun_drake import scene
from shunjun_drake.errors import ConfigError
from shunjun_drake.hits import MAX_CONTACT_FORCE_N, classify_strike
from shunjun_drake.planning.certify import limit_report, valid_part_depth
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.path import overlapped_swing, straight_time_at, swing_trajectory
from shunjun_drake.planning.planner import plan_strike
from shunjun_drake.planning.strike import PlannerOptions, StrikeRequest
from shunjun_drake.planning.system import StrikePlanner
from shunjun_drake.planning.through import strike_direction, tip_velocity
from shunjun_drake.planning.waypoints import load_waypoints
from shunjun_drake.robot import seed_measured
from shunjun_drake.rules import TECHNIQUE_TARGET
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.scenario import Scenario
from shunjun_drake.station.steps import measure_joint

#: The sim's tip speed at the first contact is within this of the setting.
SPEED_TOLERANCE = 0.10


@pytest.fixture(scope="module")
def model():
    return PlanningModel(seed_measured(), opponent=scene.OpponentPlacement())


def request(model, technique):
    return StrikeRequest(technique, list(model.target_centre_O_to_A(TECHNIQUE_TARGET[technique])),
                         request_id=1)


def follow_through_depth(model, plan):
    """The deepest the valid part goes into the target past the strike posture, from the
    plan's own trajectory sampled every 0.2 ms [m]."""
    t = np.arange(plan.strike_time_s, plan.strike_time_s + 0.3, 2e-4)
    q = plan.trajectory.vector_values(np.clip(t, 0, plan.duration_s)).T
    return float(valid_part_depth(model, q, plan.posture).max())


@pytest.mark.parametrize("technique", ["men", "kote", "do", "tsuki"])
def test_the_plan_meets_the_target_at_the_contact_speed(model, technique):
    options = PlannerOptions()
    plan = plan_strike(request(model, technique), model=model, options=options)
    v = tip_velocity(model, plan.trajectory, plan.contact_time_s)[0]
    speed = float(np.linalg.norm(v))
    assert speed == pytest.approx(plan.figures["contact_speed_m_s"], rel=1e-6)
    if technique == "tsuki":
        # A thrust along the shinai: the joints' speed limits allow ~0.6 m/s of it.
        assert 0.4 < speed <= 1.02 * options.contact_speed_m_s
    else:
        assert speed == pytest.approx(options.contact_speed_m_s, rel=0.03)
    # Along the technique's direction (into the target), within 30 degrees.
    n = strike_direction(model, plan.posture)
    assert np.degrees(np.arccos(v @ n / speed)) < 30.0
    # Moving at the strike posture, then stopped beyond it: the follow-through goes no
    # deeper than the bound, and the whole plan keeps every limit.
    qd = plan.trajectory.derivative(1).value(plan.strike_time_s).ravel()
    assert np.abs(qd).max() > 1.0
    assert 0.0 < follow_through_depth(model, plan) <= options.max_penetration_m + 5e-4
    r = model.robot
    rep = limit_report(plan.trajectory, r.lower, r.upper, r.velocity_limit,
                       r.acceleration_limit, dt_s=5e-4)
    assert rep.max_velocity_ratio <= 1.0 and rep.max_acceleration_ratio <= 1.0
    assert rep.position_margin_rad >= 0.0


def test_contact_speed_zero_is_the_touch_at_rest(model):
    plan = plan_strike(request(model, "men"), model=model,
                       options=PlannerOptions(contact_speed_m_s=0.0))
    qd = plan.trajectory.derivative(1).value(plan.strike_time_s).ravel()
    np.testing.assert_allclose(qd, np.zeros(5), atol=1e-9)
    assert plan.figures["follow_through_depth_m"] == 0.0
    assert plan.figures["contact_speed_m_s"] < 1.0
    # No deeper than the aim (3 mm) and its 4 mm of overshoot.
    assert follow_through_depth(model, plan) <= 0.007 + 5e-4


def test_the_penetration_bound_shortens_the_follow_through(model):
    fast = plan_strike(request(model, "men"), model=model)
    bound = 0.012
    short = plan_strike(request(model, "men"), model=model,
                        options=PlannerOptions(max_penetration_m=bound))
    assert follow_through_depth(model, short) <= bound + 5e-4
    assert follow_through_depth(model, fast) > bound + 0.01
    # Less room to stop in: the contact is slower.
    assert short.figures["contact_speed_m_s"] < 0.95 * fast.figures["contact_speed_m_s"]


@pytest.mark.parametrize("change", [dict(contact_speed_m_s=-1.0),
                                    dict(contact_speed_m_s=float("nan")),
                                    dict(max_penetration_m=0.5)])
def test_bad_strike_options_are_refused_before_planning(model, change):
    name = next(iter(change))
    with pytest.raises(ConfigError, match=f"PlannerOptions.{name}"):
        plan_strike(request(model, "men"), model=model,
                    options=dataclasses.replace(PlannerOptions(), **change))


def simulate(technique, *, options=None, scenario=None):
    """(verdict, contacts, plan) of one strike by the StrikePlanner on the simulated station."""
    scenario = scenario or Scenario(true_robot="seed_measured", robot="seed_measured")
    model = PlanningModel(seed_measured(), opponent=scenario.opponent,
                          camera_pose=scenario.camera_pose)
    req = request(model, technique)
    plan = plan_strike(req, model=model, options=options)
    builder = DiagramBuilder()
    station = builder.AddSystem(make_station(scenario))
    planner = builder.AddSystem(StrikePlanner(model, options=options))
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(req)))
    builder.Connect(source.get_output_port(), planner.GetInputPort("request"))
    builder.Connect(planner.GetOutputPort("position"), station.GetInputPort("position"))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(plan.duration_s + 0.1)
    contacts = list(station.GetOutputPort("contacts").Eval(
        station.GetMyContextFromRoot(simulator.get_context())))
    return classify_strike(contacts, technique), contacts, plan


def test_a_faster_strike_lands_at_its_own_speed():
    """At 2 m/s the shinai meets the men at 2 m/s in simulation (a swing stopping at the
    strike posture arrives at ~1.3 m/s, the servos lagging it; at 1.5 m/s, 1.5)."""
    options = PlannerOptions(contact_speed_m_s=2.0)
    outcome, contacts, _ = simulate("men", options=options)
    assert outcome.result == "valid_hit", outcome.message
    first = contacts[0]
    assert first.on_target
    assert first.tip_speed_m_s == pytest.approx(2.0, rel=SPEED_TOLERANCE)
    assert 0.0 < first.peak_force_n <= MAX_CONTACT_FORCE_N
    assert first.impulse_n_s > 0.0


def test_a_contact_harder_than_the_bound_is_a_breakage():
    """The same men strike, on servos and a shinai that take only 10 N, is a foul."""
    scenario = Scenario(true_robot="seed_measured", robot="seed_measured",
                        max_contact_force_n=10.0)
    outcome, contacts, _ = simulate("men", scenario=scenario)
    assert outcome.result == "foul" and "breakage" in outcome.message, outcome.message
    assert max(c.peak_force_n for c in contacts) > 10.0
    assert all(c.on_target for c in contacts)        # nothing but the men was touched


@pytest.mark.parametrize("joint", [0, 4])
def test_the_planning_limits_are_what_the_simulated_servos_do(joint):
    """The planner's acceleration limits are measured from the simulated servos' step
    responses: at most what the joint achieves, and no more than 10 % below it."""
    measured = measure_joint(Scenario(true_robot="seed_measured", robot="seed_measured"),
                             joint, 0.8, [0.3, 0.0, 0.8, 0.0, 0.3])
    limit = float(seed_measured().acceleration_limit[joint])
    assert 0.9 * measured["acceleration_rad_s2"] <= limit <= measured["acceleration_rad_s2"]
    assert seed_measured().velocity_limit[joint] <= measured["peak_speed_rad_s"]


def test_an_overlapped_swing_blends_through_the_wind_up():
    """The segments of the synchronized swing, each begun before the one before ends:
    shorter, from rest to rest at the same postures, no joint stopping at the wind-up
    that keeps its direction, and on the straight line onto the target once the blend
    is over; with no overlap it is the synchronized swing itself."""
    robot = seed_measured()
    v, a = robot.velocity_limit, robot.acceleration_limit
    wp = load_waypoints(robot=robot)
    P = np.array([wp.home_posture, wp.posture("windup_front"), wp.seed("men", "front")])
    sync = swing_trajectory(P, v, a)
    same, _ = overlapped_swing(P, v, a, overlap=0.0)
    t = np.linspace(0.0, sync.end_time(), 200)
    np.testing.assert_allclose(same.vector_values(t), sync.vector_values(t), atol=1e-9)
    blend, t_last = overlapped_swing(P, v, a)
    assert blend.end_time() < 0.85 * sync.end_time()
    for k, q in ((0, P[0]), (-1, P[-1])):
        tk = [blend.start_time(), blend.end_time()][k]
        np.testing.assert_allclose(blend.value(tk).ravel(), q, atol=1e-12)
        np.testing.assert_allclose(blend.derivative(1).value(tk).ravel(), 0.0, atol=1e-12)
    # The shoulder rises all the way (home -> wind-up -> strike): it never stops between
    # (past its first and before its last 50 ms).
    tt = np.linspace(0.05, blend.end_time() - 0.05, 2001)
    assert blend.derivative(1).vector_values(tt)[0].min() > 0.5
    assert sync.derivative(1).vector_values(np.linspace(0.05, sync.end_time() - 0.05,
                                                        2001))[0].min() < 0.01
    # After the blend: on the line from the wind-up to the strike posture.
    seg = P[2] - P[1]
    q = blend.vector_values(np.linspace(t_last, blend.end_time(), 50)).T - P[1]
    off = q - np.outer(q @ seg / (seg @ seg), seg)
    assert np.abs(off).max() < 1e-9
    # Before it, off the line (it is a blend).
    q0 = blend.value(0.5 * t_last).ravel() - P[1]
    assert np.abs(q0 - (q0 @ seg / (seg @ seg)) * seg).max() > 0.05
    # The straight segment's own clock: where it is a fraction of the way, at every phase.
    line = swing_trajectory(P[1:], v, a)
    for f in (0.0, 0.01, 0.3, 0.5, 0.9, 0.995, 1.0):
        np.testing.assert_allclose(line.value(straight_time_at(P[1], P[2], v, a, f)).ravel(),
                                   P[1] + f * seg, atol=1e-9)


@pytest.mark.parametrize("technique", ["men", "kote", "do", "tsuki"])
def test_the_blended_strike_keeps_every_limit_unstretched(model, technique):
    """Every technique is planned on the blended path; TOPP-RA's steps at its breaks keep
    the limits, so the dense check need not stretch the swing (a dō's wrist reversal
    broke them by 13 % when the piece ending at a break went unchecked, and the whole
    swing was stretched 7 %), and the contact comes sooner than stopping at the wind-up."""
    plan = plan_strike(request(model, technique), model=model)
    assert plan.figures["geometry"] == "overlap"
    assert plan.figures["limits"]["time_scale"] < 1.005
    assert plan.figures["contact_vs_bangbang"] < (1.0 if technique == "tsuki" else 0.93)
