"""An opponent that moves: its profiles, its joints in the station, the truth of its targets,
the tracker's prediction at contact, the abort's retrace, and a strike that lands on it."""

import dataclasses
import types

import numpy as np
import pytest
from pydrake.geometry import Role
from pydrake.systems.analysis import Simulator
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.app.bout import BoutOptions, make_bout, play_bout
from shunjun_drake.app.match import CalibrationStep, camera_pose_from, fit_opponent, look
from shunjun_drake.app.moving import contact_errors, true_target_A
from shunjun_drake.app.sweep import SweepOptions, make_jobs, run_bout
from shunjun_drake.calibration import apply_calibration
from shunjun_drake.errors import ConfigError
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.moving import LeadOptions, retrace
from shunjun_drake.robot import resolve_robot
from shunjun_drake.rules import MatchRules
from shunjun_drake.scene.motion import PROFILES, OpponentMotion, motion_samples
from shunjun_drake.scene.placement import X_WA, target_centre_A
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.scenario import Scenario, load_scenario
from shunjun_drake.tracking import MultiTargetTracker
from tests.test_bout import true_calibration


@pytest.mark.parametrize("profile", [p for p in PROFILES if p != "still"])
def test_every_profile_moves_at_its_speed_within_its_ground_and_is_seeded(profile):
    m = OpponentMotion(profile=profile, speed_m_s=0.2, seed=4)
    t, q, v = motion_samples(m, 20.0)
    lever = np.array([1.0, 1.0, 0.10, 0.12])[:, None]
    speed = np.linalg.norm(v * lever, axis=0)
    assert speed.max() == pytest.approx(0.2, rel=0.02)          # cruise (or peak) speed
    assert np.all(np.abs(q[:2]) <= 2 * m.amplitude_m + 1e-9)
    assert np.all(np.abs(q[3]) <= 2 * np.radians(m.guard_deg) + 1e-9)
    assert np.allclose(q[:, 0], 0.0)                            # starts where it stands
    np.testing.assert_array_equal(q, motion_samples(m, 20.0)[1])
    assert not np.array_equal(q, motion_samples(dataclasses.replace(m, seed=5), 20.0)[1])
    # The velocities are the positions' derivative (but at a hard stop's last step).
    assert np.median(np.abs(np.gradient(q, t, axis=1) - v)) < 0.01


def test_a_still_or_zero_speed_opponent_does_not_move_and_bad_motions_are_refused():
    for m in (OpponentMotion(), OpponentMotion(profile="sway", speed_m_s=0.0)):
        assert not m.moving
        assert not motion_samples(m, 2.0)[1].any()
    with pytest.raises(ConfigError, match="speed_m_s"):
        load_scenario(data="opponent_motion:\n  profile: sway\n  speed_m_s: 3.0\n")
    with pytest.raises(ConfigError, match="profile"):
        load_scenario(data="opponent_motion:\n  profile: dance\n  speed_m_s: 0.1\n")


def test_the_simulated_opponent_follows_its_profile_and_its_targets_truth_is_where_it_is():
    scenario = Scenario(opponent=dataclasses.replace(Scenario().opponent, member=3),
                        opponent_motion=OpponentMotion(profile="mixed", speed_m_s=0.2, seed=1))
    station = make_station(scenario)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    simulator.AdvanceTo(1.5)
    sc = station.GetMyContextFromRoot(context)
    q = station.GetOutputPort("opponent_state").Eval(sc)[:4]
    t, q_profile, _ = motion_samples(scenario.opponent_motion, 1.5)
    assert np.abs(q[:2] - q_profile[:2, -1]).max() < 0.003       # the PD follows within 3 mm
    assert np.linalg.norm(q[:2]) > 0.01                          # it has moved
    query = station.GetOutputPort("query_object").Eval(sc)
    inspector = query.inspector()
    for gid in inspector.GetAllGeometryIds(Role.kProximity):
        model, _, part = inspector.GetName(gid).partition("::")
        if model == "opponent" and part in ("men", "kote", "do"):
            p_A = X_WA.inverse() @ query.GetPoseInWorld(gid).translation()
            # The part's pose is its centre for these members' shapes.
            np.testing.assert_allclose(true_target_A(scenario, part, q), p_A, atol=1e-6)
            assert np.linalg.norm(p_A - target_centre_A(part, scenario.opponent)) > 0.005


def test_the_planning_model_and_a_still_scenario_keep_the_welded_opponent():
    station = make_station(Scenario())
    assert not station.HasOutputPort("opponent_state")
    assert station.plant().num_positions() == 5


def test_an_aborted_swing_brakes_along_its_path_and_retraces_it_home():
    traj = PiecewisePolynomial.CubicHermite(
        [0.0, 0.5], np.array([[0.0, 1.0]] * 5), np.array([[0.0, 0.0]] * 5))
    plan = types.SimpleNamespace(trajectory=traj, duration_s=0.5)
    back, duration = retrace(plan, 0.2, 0.08)
    q0 = traj.value(0.2).ravel()
    np.testing.assert_allclose(back.value(0.0).ravel(), q0, atol=1e-9)
    np.testing.assert_allclose(back.value(duration).ravel(), traj.value(0.0).ravel(), atol=1e-9)
    peak = max(back.value(s)[0, 0] for s in np.linspace(0, duration, 200))
    assert peak == pytest.approx(traj.value(0.24)[0, 0], abs=2e-3)  # on brake_s / 2 at most
    assert duration == pytest.approx(0.2 + 2 * 0.08, abs=0.005)
    with pytest.raises(ConfigError, match="brake_s"):
        LeadOptions(brake_s=0.5, commit_before_contact_s=0.1).validate()


def test_the_tracker_predicts_a_moving_target_at_contact_better_than_where_it_was():
    """Frames of the simulated opponent's true men at 20 Hz with a detector's 2 mm noise:
    predicted 0.35 s ahead (a men strike's lead), the error is under the distance the
    target moves in that time."""
    scenario = Scenario(opponent_motion=OpponentMotion(profile="sway", speed_m_s=0.1, seed=2))
    t, q, _ = motion_samples(scenario.opponent_motion, 12.0)
    rng = np.random.default_rng(0)
    tracker = MultiTargetTracker()
    cov = np.eye(3) * 0.002 ** 2
    seen = types.SimpleNamespace
    errors, moved = [], []
    for i in range(0, len(t) - 40, 5):
        p = true_target_A(scenario, "men", q[:, i])
        tracker.update(t[i], [seen(kind="men", position_A=p + rng.normal(0, 0.002, 3),
                                   covariance_A=cov)])
        if t[i] > 2.0:
            truth = true_target_A(scenario, "men", q[:, i + 35])
            errors.append(np.linalg.norm(tracker.best("men").predict(t[i + 35]).position_A
                                         - truth))
            moved.append(np.linalg.norm(p - truth))
    # A sway turns within a strike's lead (a sine of 1.7-2.5 s at 10 cm/s): the prediction
    # beats aiming where the target was, and stays within 2 cm.
    assert np.median(errors) < 0.8 * np.median(moved), (np.median(errors), np.median(moved))
    assert np.median(errors) < 0.02


@pytest.mark.slow
def test_a_strike_on_a_swaying_opponent_lands_where_the_tracker_led_it():
    """Closed loop against the shipped opponent swaying at 10 cm/s: camera at 20 Hz ->
    detector -> CameraToArm -> TargetTracker -> selector -> TrackingStrikePlanner. The men
    is struck with the valid part, aimed at the plan's own contact time (the contact time
    settled over the iterations), and the aim was within 2 cm of the target's true centre
    at the contact; nothing else was touched."""
    scenario = dataclasses.replace(
        load_scenario("diagrams/sim_camera.yaml"),
        opponent_motion=OpponentMotion(profile="sway", speed_m_s=0.1, seed=2))
    cal = true_calibration(scenario.robot)
    robot = apply_calibration(resolve_robot(scenario.robot), cal)
    seen = look(scenario, CalibrationStep(cal, robot, 0, 0, 0, 0, 0, 0, None))
    model = PlanningModel(robot, opponent=fit_opponent(seen.targets_A),
                          camera_pose=camera_pose_from(cal))
    options = BoutOptions(duration_s=8.0, camera_rate_hz=20.0, selector_period_s=0.02,
                          selector_offset_s=0.01, tracking=True)
    bout = make_bout(scenario, cal, robot, model, rules=MatchRules(techniques=["men"]),
                     options=options)
    result = play_bout(bout, options)
    landed = [s for s in result.strikes if s.planned and not s.aborted]
    assert landed, [(s.technique, s.message) for s in result.strikes]
    strike = landed[0]
    assert strike.outcome.result == "valid_hit", strike.outcome.message
    lead = strike.lead
    assert lead["iterations"] >= 2
    assert abs(lead["contact_times_s"][-1] - lead["contact_times_s"][-2]) <= 0.005 or \
        lead["iterations"] == 4
    (error,) = [e for e in contact_errors([strike], scenario, result.opponent_states)]
    assert error["error_m"] < 0.02, error
    # The model's opponent was moved to where the tracks had it (a 10 cm/s sway: some cm).
    assert error["opponent_shift_m"] < 0.08, error
    assert 0.2 < error["frame_to_contact_s"] < 0.6
    assert not any(s.outcome and s.outcome.result == "foul" for s in result.strikes)


@pytest.mark.slow
def test_a_swaying_opponents_shinai_is_met_neither_before_nor_after_a_contact():
    """The moving benchmark's bout of member 2 swaying at 10 cm/s: before the path checks
    followed the opponent along its predicted path, two men swings met its shinai (one
    0.22 s before its contact, where the opponent then stood 18 mm nearer, one on its
    way home 0.5 s after). Every strike made lands with the valid part."""
    options = SweepOptions(opponents=[2], placements=1, opponent_speeds=[0.1],
                           motion_profile="sway", tracking=True, each_technique=2).validate()
    (job,) = make_jobs(options, load_scenario("sim_camera"), true_calibration("nominal"))
    line = run_bout(job)
    assert line["error"] is None, line["error"]
    made = [s for s in line["strikes"] if s["planned"]]
    assert len(made) >= 6, line["strikes"]
    assert all(s["result"] == "valid_hit" for s in made), made
