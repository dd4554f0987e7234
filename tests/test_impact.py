"""A thrust's impact: the arm's effective mass at the contact (with the servos' rotor
inertia), the predicted peak force, and the contact speed capped to keep it in bounds."""

import numpy as np
import pytest

from shunjun_drake import scene
from shunjun_drake.hits import MAX_CONTACT_FORCE_N
from shunjun_drake.planning.impact import effective_mass_kg, impact_force_n, impact_speed_cap
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import plan_strike
from shunjun_drake.planning.strike import PlannerOptions, StrikeRequest
from shunjun_drake.planning.through import strike_direction
from shunjun_drake.robot import seed_measured
from shunjun_drake.station.scenario import Scenario
from tests.test_through import simulate as simulate_strike

#: Member 2 standing far, to one side and turned: the thrust reaches it with the
#: shoulder and elbow nearly in line with the shinai (~1.1 kg at the tip; the default
#: placement's thrust ~0.33 kg). Uncapped it lands at ~128 N.
HEAVY = scene.OpponentPlacement(distance_m=0.52, lateral_m=-0.06, yaw_deg=20.0, member=2)
#: No force bound: the plan the contact speed alone decides.
UNBOUNDED = PlannerOptions(max_contact_force_n=1e4)


def thrust(placement, options=None):
    model = PlanningModel(seed_measured(), opponent=placement)
    request = StrikeRequest("tsuki", list(model.target_centre_O_to_A("men")), request_id=1)
    return model, request, plan_strike(request, model=model, options=options)


@pytest.fixture(scope="module")
def light():
    return thrust(scene.OpponentPlacement())


@pytest.fixture(scope="module")
def heavy():
    return thrust(HEAVY)


def test_effective_mass_carries_the_servos_rotor_inertia(light):
    model, _, plan = light
    robot = model.robot
    bare = PlanningModel(robot.replace(rotor_inertia_kgm2=[0.0] * 5))
    q, n = plan.posture.q_true, strike_direction(model, plan.posture)
    ctx, ctx0 = model.dynamics_context(), bare.dynamics_context()
    model.plant.SetPositions(ctx, q)
    bare.plant.SetPositions(ctx0, q)
    # The arm's SDF gives each joint its servo's reflected inertia (Drake's mass matrix
    # adds it on the diagonal), and the arm is heavier along the thrust for it.
    np.testing.assert_allclose(
        np.diag(model.plant.CalcMassMatrix(ctx) - bare.plant.CalcMassMatrix(ctx0)),
        robot.rotor_inertia_kgm2, rtol=1e-9)
    with_rotors = effective_mass_kg(model, q, 0.0, n)
    without = effective_mass_kg(bare, q, 0.0, n)
    assert 0.15 < without < 0.25 and 0.3 < with_rotors < 0.4   # the rotors weigh most
    assert plan.figures["effective_mass_kg"] == pytest.approx(with_rotors)


def test_a_heavy_thrust_is_slowed_to_stay_under_the_force_bound(light, heavy):
    options = PlannerOptions()
    bound = options.contact_force_margin * options.max_contact_force_n
    _, _, light_plan = light
    heavy_model, request, heavy_plan = heavy
    f = heavy_plan.figures
    assert f["effective_mass_kg"] > 3 * light_plan.figures["effective_mass_kg"]
    # Unbounded, the heavy thrust comes in at ~0.5 m/s (the joints' limit), predicted
    # well over the limit; bounded, at its cap, predicted within the bound.
    free = plan_strike(request, model=heavy_model, options=UNBOUNDED).figures
    assert free["contact_speed_m_s"] > 0.45
    assert impact_force_n(f["effective_mass_kg"], free["contact_speed_m_s"],
                          options) > MAX_CONTACT_FORCE_N
    assert f["contact_speed_cap_m_s"] == pytest.approx(impact_speed_cap(f["effective_mass_kg"],
                                                                        options))
    assert f["contact_speed_m_s"] < 0.5 * free["contact_speed_m_s"]
    assert f["contact_speed_m_s"] <= f["contact_speed_cap_m_s"] + 0.01   # the timing grid
    assert f["predicted_contact_force_n"] <= bound * 1.01
    assert impact_force_n(f["effective_mass_kg"], f["contact_speed_cap_m_s"],
                          options) == pytest.approx(bound)
    # The light thrust's cap is above what its joints allow: its plan is the unbounded one.
    lf = light_plan.figures
    assert lf["contact_speed_cap_m_s"] > lf["contact_speed_m_s"]
    assert lf["predicted_contact_force_n"] < bound
    model0, request0, _ = light
    free0 = plan_strike(request0, model=model0, options=UNBOUNDED)
    assert lf["contact_speed_m_s"] == free0.figures["contact_speed_m_s"]
    np.testing.assert_array_equal(light_plan.servo_angles_at([0.1, 0.2, 0.3]),
                                  free0.servo_angles_at([0.1, 0.2, 0.3]))


def test_a_swing_keeps_the_contact_speed(light):
    model, _, _ = light
    plan = plan_strike(StrikeRequest("men", list(model.target_centre_O_to_A("men")),
                                     request_id=1), model=model)
    assert plan.figures["contact_speed_m_s"] == pytest.approx(1.5, rel=0.02)
    assert "predicted_contact_force_n" not in plan.figures


def simulate(placement, options):
    """(verdict, plan) of a tsuki at `placement` by the StrikePlanner on the simulated station."""
    outcome, _, plan = simulate_strike(
        "tsuki", options=options,
        scenario=Scenario(true_robot="seed_measured", robot="seed_measured", opponent=placement))
    return outcome, plan


def test_a_heavy_thrust_lands_under_the_force_limit_in_simulation():
    free, _ = simulate(HEAVY, UNBOUNDED)
    assert free.peak_force_n > MAX_CONTACT_FORCE_N      # what the bound is for
    outcome, plan = simulate(HEAVY, PlannerOptions())
    assert outcome.result == "valid_hit", outcome.message
    assert outcome.peak_force_n < 0.9 * MAX_CONTACT_FORCE_N
    # The impact model bounds the simulated peak.
    assert outcome.peak_force_n <= plan.figures["predicted_contact_force_n"]
