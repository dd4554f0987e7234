"""The hit probability of a plan (planning/probability.py) and the selector's choice by it."""

import dataclasses

import numpy as np
import pytest

from shunjun_drake import scene
from shunjun_drake.app.odds import calibration_uncertainty
from shunjun_drake.calibration import (
    apply_calibration,
    calibration_from_result,
    generate_poses,
    solve_calibration,
)
from shunjun_drake.calibration.synthetic import make_synthetic
from shunjun_drake.errors import ConfigError
from shunjun_drake.hits_geometry import GeometryJudge
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.likelihood import PlanLikelihood
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import plan_strike
from shunjun_drake.planning.probability import (
    ProbabilityOptions,
    StrikeUncertainty,
    attach_probability,
    hit_probability,
    judge_draws,
    map_jacobian,
    request_uncertainty,
    shinai_spheres,
)
from shunjun_drake.planning.probability_kernels import (
    FOUL,
    MISS,
    VALID,
    WRONG_PART,
    first_touch_verdicts,
)
from shunjun_drake.planning.strike import StrikeRequest
from shunjun_drake.robot import nominal, seed_measured
from shunjun_drake.rules import Attack, MatchRules
from shunjun_drake.strategy import SelectorConfig, StrikeSelector, choose_strike, load_selector_config

PLACEMENT = scene.OpponentPlacement()
VERDICTS = {VALID: "valid_hit", FOUL: "foul", WRONG_PART: "wrong_part", MISS: "miss"}


@pytest.fixture(scope="module")
def model():
    return PlanningModel(seed_measured(), opponent=PLACEMENT)


@pytest.fixture(scope="module")
def plans(model):
    out = {}
    for technique in ("men", "kote"):
        target = model.target_centre_O_to_A(technique)
        out[technique] = plan_strike(StrikeRequest(technique, list(target)), model=model)
    return out


def isotropic(sigma_m: float, **kw) -> StrikeUncertainty:
    return StrikeUncertainty(target_covariance_A=sigma_m ** 2 * np.eye(3), **kw)


def test_a_centred_strike_with_a_tiny_covariance_lands_and_the_odds_fall_as_it_grows(
        model, plans):
    p = [hit_probability(model, plans["men"], isotropic(s)).valid
         for s in (1e-4, 0.015, 0.03, 0.06)]
    assert p[0] == 1.0
    assert p[0] >= p[1] > p[2] > p[3]
    assert p[3] < 0.5
    # the kote is smaller than the men: at the same covariance it is likelier missed
    kote = hit_probability(model, plans["kote"], isotropic(0.03)).valid
    assert kote < p[2]


def test_the_odds_fall_as_the_target_moves_off_the_aim(model, plans):
    plan = plans["men"]
    _, R = forward_kinematics(plan.posture.q_servo + model.robot.offsets,
                              model.robot.lengths3_m)
    along = R[5][:, 2]                         # the shinai's direction at the strike
    # toward the hilt: the contact (5 cm from the tip) leaves the 10 cm valid part
    p = [hit_probability(model, plan, isotropic(0.005, bias_A=-d * along)).valid
         for d in (0.0, 0.04, 0.05, 0.065)]
    assert p[0] == 1.0
    assert p[0] >= p[1] > p[2] > p[3]
    assert p[3] < 0.05


def test_a_single_draw_is_judged_as_the_geometry_judge_judges_the_moved_opponent(
        model, plans):
    """Zero covariance and a bias: the estimate is 0 or 1, and it agrees with the hit judge
    (signed distances of the Drake scene) on the plan's motion with the opponent moved."""
    plan = plans["men"]
    _, R = forward_kinematics(plan.posture.q_servo + model.robot.offsets,
                              model.robot.lengths3_m)
    along = R[5][:, 2]
    R_WA = model.X_WA.rotation().matrix()
    t = np.arange(0.0, 0.5 * plan.duration_s, 0.002)
    q = np.asarray(plan.trajectory.vector_values(t)).T + model.robot.offsets
    verdicts = {}
    for d in (0.0, 0.08, 0.14, -0.07):
        bias = d * along
        predicted = hit_probability(model, plan, StrikeUncertainty(bias_A=bias),
                                    ProbabilityOptions(samples=16))
        dW = R_WA @ bias
        moved = dataclasses.replace(PLACEMENT, distance_m=PLACEMENT.distance_m + dW[0],
                                    lateral_m=PLACEMENT.lateral_m + dW[1],
                                    height_m=PLACEMENT.height_m + dW[2])
        outcome = GeometryJudge(model.robot, opponent=moved).judge(
            t, q, [("men", 0.0, t[-1] + 1.0)])[0]
        assert predicted.valid in (0.0, 1.0)
        assert predicted.valid == float(outcome.valid), (d, predicted, outcome.result)
        verdicts[d] = outcome.result
    assert verdicts[0.0] == "valid_hit" and set(verdicts.values()) != {"valid_hit"}


def test_draws_whose_elbow_is_off_are_judged_fouls_where_the_arm_touches_itself_or_the_stand(
        model, plans):
    """Zero offsets a few degrees off move the forearm into the upper arm or our stand's
    shoulder servo before the kote is struck (the hit judge's foul): each draw's verdict
    agrees with the GeometryJudge of that true arm, those fouls included."""
    plan = plans["kote"]
    robot = model.robot
    n = 12
    d_off = np.zeros((n, 5))
    d_off[:, 1:] = np.random.default_rng(3).normal(0.0, 0.04, (n, 4))
    predicted = judge_draws(model, plan, np.zeros((n, 3)), np.zeros((n, 3)), d_off)
    t = np.arange(0.0, 0.5 * plan.duration_s, 0.002)
    q = np.asarray(plan.trajectory.vector_values(t)).T
    touched = set()
    for k in range(n):
        true = dataclasses.replace(robot, joint_offsets_rad=list(robot.offsets + d_off[k]))
        outcome = GeometryJudge(true, opponent=PLACEMENT).judge(
            t, q + true.offsets, [("kote", 0.0, t[-1] + 1.0)])[0]
        assert VERDICTS[predicted[k]] == outcome.result, (k, outcome.message)
        if outcome.result == "foul":
            touched.add(outcome.message.split(" touched ")[1].split(" at ")[0])
    assert {"shunjun_arm::lower_arm_b_link", "stand::shoulder_servo"} <= touched, touched


def test_the_first_touch_is_placed_between_the_samples():
    """A shinai moving 8 cm in one step meets a target 1 cm before the obstacle behind it:
    both are touched at the step's end, but the target was met first (valid), and with
    the obstacle in front it is a foul; the touch is placed within the step."""
    radius = 0.001
    wrist = np.array([[[0.0, 0.0, 0.0], [0.08, 0.0, 0.0]]])        # one draw, two steps
    direction = np.tile([0.0, 0.0, 1.0], (1, 2, 1))
    eye = np.tile(np.eye(3), (2, 1, 1))
    for obstacle_from, expected in ((0.06, VALID), (0.04, FOUL)):
        half = 0.5 * (0.2 - obstacle_from)
        cross = np.tile([1.0, 0.0, 0.0], (1, 2, 1))
        verdicts, when = first_touch_verdicts(
            wrist, direction, cross, np.cross(direction, cross), np.zeros((1, 1)),
            np.zeros((1, 2)), np.array([radius]), np.zeros((1, 3)), np.array([True]),
            np.ones((2, 2), dtype=bool), np.array([0, 2]),
            np.array([[0.07, 0.0, 0.0], [obstacle_from + half, 0.0, 0.0]]), eye,
            np.array([[0.02, 0.0, 0.0], [half, 0.05, 0.05]]), np.array([0, 2]))
        assert verdicts[0] == expected
        first = min(0.05, obstacle_from) - radius
        assert abs(when[0] - first / 0.08) < 1 / 32, when


def test_the_shinai_ends_at_its_flat_tip():
    """The spheres stay within the shinai's cylinder (none reaches past the tip, as a
    capsule's cap would by a radius) and cover its end: every point of the tip's face and
    of its side over the last radius of length is within 2.1 mm of a sphere."""
    L4, r = 0.31, 0.011
    along, offsets, radii = shinai_spheres(L4, r, 0.008)
    assert np.all(along + radii <= L4 + 1e-12)
    assert np.all(np.hypot(*offsets.T) + radii <= r + 1e-12)
    rng = np.random.default_rng(0)
    rho, angle = r * np.sqrt(rng.uniform(0, 1, 2000)), rng.uniform(0, 2 * np.pi, 2000)
    face = np.stack([L4 + 0 * rho, rho * np.cos(angle), rho * np.sin(angle)], axis=1)
    side = np.stack([L4 - rng.uniform(0, r, 2000), r * np.cos(angle), r * np.sin(angle)],
                    axis=1)
    centres = np.column_stack([along, offsets])
    for surface in (face, side):
        gap = (np.linalg.norm(surface[:, None] - centres[None], axis=-1) - radii).min(axis=1)
        assert gap.max() < 2.1e-3, gap.max()


def test_the_calibration_moves_the_target_as_its_camera_map_says(model, plans):
    """Only the camera map's 8 parameters move a seen target; a translation of the map by
    dt moves it by -R^T dt; the lengths' and offsets' errors move the arm instead."""
    x = np.zeros(15)
    x[6:8] = 1.0
    x[8:11] = seed_measured().lengths3_m
    J = map_jacobian(x, [0.1, -0.05, 0.4])
    np.testing.assert_allclose(J[:, 3:6], -np.eye(3), atol=1e-6)
    cov = np.zeros((15, 15))
    cov[12, 12] = 0.1 ** 2                   # the elbow's zero offset, 0.1 rad
    p = hit_probability(model, plans["kote"], StrikeUncertainty(x, cov)).valid
    assert p < 0.9
    cov[12, 12] = 1e-5 ** 2
    assert hit_probability(model, plans["kote"], StrikeUncertainty(x, cov)).valid == 1.0


def test_each_plan_carries_its_probability_and_the_request_its_covariance(model, plans):
    plan = dataclasses.replace(plans["men"], figures=dict(plans["men"].figures))
    attach_probability(model, plan, isotropic(1e-4))
    assert plan.figures["hit_probability"] == 1.0
    assert plan.figures["hit_outcomes"]["samples"] == ProbabilityOptions().samples
    request = StrikeRequest("men", [0, 0, 0.4], covariance_A=(4e-4 * np.eye(3)).tolist())
    u = request_uncertainty(isotropic(1e-4), request)
    np.testing.assert_allclose(u.target_covariance_A, 4e-4 * np.eye(3))
    assert request_uncertainty(isotropic(1e-4), StrikeRequest()).target_covariance_A[0, 0] == 1e-8


@pytest.mark.parametrize("bad, message", [
    (dict(target_covariance_A=np.ones((2, 2))), "3x3"),
    (dict(target_covariance_A=np.array([[1e-4, 1e-5, 0], [0, 1e-4, 0], [0, 0, 1e-4]])),
     "not symmetric"),
    (dict(prediction_covariance_A=-1e-4 * np.eye(3)), "positive semi-definite"),
    (dict(calibration_covariance=np.eye(15)), "together"),
    (dict(bias_A=[0.0, np.nan, 0.0]), "bias_A"),
])
def test_bad_uncertainty_is_a_typed_error(model, plans, bad, message):
    with pytest.raises(ConfigError, match=message):
        hit_probability(model, plans["men"], StrikeUncertainty(**bad))


def test_bad_options_are_a_typed_error(model, plans):
    with pytest.raises(ConfigError, match="samples"):
        hit_probability(model, plans["men"], isotropic(1e-3), ProbabilityOptions(samples=1))


def test_the_selector_picks_the_likelier_technique():
    rules = MatchRules()
    seen = {"men": 0, "kote": 0, "do": 0}
    odds = {"men": 0.4, "kote": 0.9, "do": 0.7}
    rng = np.random.default_rng(0)
    for _ in range(5):
        assert choose_strike([], 0.0, seen, rules, rng, choice="most_likely",
                             likelihood=lambda t, _: odds[t]) == ("kote", "kote")
    # kote just struck: the likeliest of the others
    assert choose_strike([Attack("kote", 0.0)], 1.0, seen, rules, rng, choice="most_likely",
                         likelihood=lambda t, _: odds[t]) == ("do", "do")
    picks = {choose_strike([], 0.0, seen, rules, rng)[0] for _ in range(50)}
    assert picks == {"men", "kote", "do"}      # uniform stays the default


def test_the_plan_likelihood_ranks_a_hidden_kote_below_a_plain_men(model):
    likelihood = PlanLikelihood(model, isotropic(0.02))

    class Seen:
        def __init__(self, kind):
            self.position_A = model.target_centre_O_to_A(kind)
            self.covariance_A = None

    men, kote = likelihood("men", Seen("men")), likelihood("kote", Seen("kote"))
    assert men > kote
    assert likelihood("men", Seen("men")) == men          # the cached plan


def test_bad_selector_config_is_a_typed_error():
    assert load_selector_config(data="choice: most_likely").choice == "most_likely"
    with pytest.raises(ConfigError, match="choice"):
        load_selector_config(data="choice: best")
    with pytest.raises(ConfigError, match="choice"):
        SelectorConfig(choice="best").validate()
    with pytest.raises(ConfigError, match="likelihood"):
        StrikeSelector(config=SelectorConfig(choice="most_likely"))
    with pytest.raises(ConfigError, match="choice"):
        choose_strike([], 0.0, {"men": 0}, MatchRules(), np.random.default_rng(0),
                      choice="best")


@pytest.mark.slow
def test_a_bout_choosing_the_likeliest_strikes_it_first_and_logs_every_probability():
    """Closed loop with ``choice: most_likely`` and a calibration uncertain by a few mm: the
    first strike is the technique whose plan is likeliest to land at the look's targets,
    and every plan carries its hit probability into the bout's strikes."""
    from shunjun_drake.app.bout import BoutOptions, make_bout, play_bout
    from shunjun_drake.app.match import CalibrationStep, camera_pose_from, fit_opponent, look
    from shunjun_drake.app.odds import calibration_uncertainty
    from shunjun_drake.calibration import PARAMETER_NAMES, Calibration, apply_calibration
    from shunjun_drake.calibration.synthetic import true_parameters
    from shunjun_drake.robot import resolve_robot
    from shunjun_drake.station.scenario import load_scenario

    scenario = load_scenario("diagrams/sim_camera.yaml")
    p = true_parameters()
    std = {n: (0.01 if n.startswith(("translation", "offset")) else 0.0)
           for n in PARAMETER_NAMES}
    cal = Calibration(robot_name=scenario.robot, rotation_vector_rad=p.rotation_vector.tolist(),
                      translation_m=p.translation_m.tolist(), scale_y=p.scale_y,
                      scale_z=p.scale_z, upper_arm_m=float(p.lengths3_m[0]),
                      lower_arm_m=float(p.lengths3_m[1]),
                      wrist_to_tip_m=float(p.lengths3_m[2]),
                      joint_offsets_rad=p.offsets5_rad.tolist(), std=std)
    robot = apply_calibration(resolve_robot(scenario.robot), cal)
    seen = look(scenario, CalibrationStep(cal, robot, 0, 0, 0, 0, 0, 0, None))
    model = PlanningModel(robot, opponent=fit_opponent(seen.targets_A),
                          camera_pose=camera_pose_from(cal))
    likelihood = PlanLikelihood(model, calibration_uncertainty(cal))
    odds = {t: likelihood(t, seen.targets_A[t]) for t in ("men", "kote", "do")}
    assert max(odds.values()) - min(odds.values()) > 0.05, odds
    options = BoutOptions(duration_s=9.0, selector=SelectorConfig("most_likely"))
    bout = make_bout(scenario, cal, robot, model,
                     rules=MatchRules(techniques=["men", "kote", "do"]), options=options)
    result = play_bout(bout, options)
    assert result.strikes[0].technique == max(odds, key=odds.get), (odds, result.strikes)
    for s in result.strikes:
        assert s.planned and 0.0 <= s.hit_probability <= 1.0


def test_the_bout_odds_use_the_calibrations_correlations_which_raise_them():
    """A calibration solved from synthetic samples keeps its covariance; the bout's odds use
    its off-diagonals, under which the camera map's and the arm's errors largely cancel: a
    kote is likelier to land than the diagonal (the standard deviations alone) says."""
    q = generate_poses(50, rng=np.random.default_rng(0), candidates=8000).q
    result = solve_calibration(make_synthetic(q, np.random.default_rng(17)).samples(),
                               robot=nominal())
    cal = calibration_from_result(result, nominal())
    full = calibration_uncertainty(cal)
    np.testing.assert_array_equal(full.calibration_covariance, np.array(cal.covariance))
    assert np.count_nonzero(full.calibration_covariance - np.diag(np.diag(
        full.calibration_covariance))) > 100
    diag = dataclasses.replace(full, calibration_covariance=np.diag(np.diag(
        full.calibration_covariance)))
    model = PlanningModel(apply_calibration(nominal(), cal), opponent=PLACEMENT)
    plan = plan_strike(StrikeRequest("kote", list(model.target_centre_O_to_A("kote"))),
                       model=model)
    # Twenty times the fit's error, where the diagonal's kote lands about half the time.
    p_full = hit_probability(model, plan, full.scaled(20)).valid
    p_diag = hit_probability(model, plan, diag.scaled(20)).valid
    assert p_full > p_diag + 0.1 and 0.3 < p_diag < 0.7, (p_full, p_diag)
