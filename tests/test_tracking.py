"""Tracking: the Kalman track recovers a known motion, association keeps kinds and decoys apart,
tracks are born and die, and the TargetTracker system predicts to now."""

from dataclasses import dataclass

import numpy as np
import pytest

from shunjun_drake.errors import ConfigError
from shunjun_drake.tracking import (
    KalmanTrack,
    MultiTargetTracker,
    TargetPrediction,
    TrackerOptions,
    process_noise,
    transition,
)


@dataclass
class Seen:
    kind: str
    position_A: np.ndarray
    covariance_A: np.ndarray


def _frames(velocity, *, rate_hz=10.0, n=20, sigma_m=0.002, seed=0, start=(0.3, 0.0, 0.4)):
    rng = np.random.default_rng(seed)
    cov = np.eye(3) * sigma_m ** 2
    for i in range(n):
        t = i / rate_hz
        p = np.asarray(start) + np.asarray(velocity) * t + rng.normal(0, sigma_m, 3)
        yield t, p, cov


def test_process_noise_and_transition_are_the_textbook_matrices():
    dt, q = 0.1, 2.0
    np.testing.assert_allclose(transition(dt, 2), [[1, dt], [0, 1]])
    np.testing.assert_allclose(transition(dt, 3), [[1, dt, dt ** 2 / 2], [0, 1, dt], [0, 0, 1]])
    np.testing.assert_allclose(process_noise(dt, 2, q), q * np.array(
        [[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]]))
    np.testing.assert_allclose(process_noise(dt, 3, q)[0], q * np.array(
        [dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6]))


@pytest.mark.parametrize("order", [2, 3])
def test_a_track_of_a_target_moving_at_a_known_speed_recovers_the_velocity(order):
    v = np.array([0.0, 0.20, -0.05])      # 20 cm/s sideways, 5 cm/s down
    track = None
    for t, p, cov in _frames(v, n=20):
        if track is None:
            track = KalmanTrack(t, p, cov, order=order, q=0.002 if order == 2 else 0.02)
        else:
            track.update(t, p, cov)
    # within 2 cm/s after 2 s (3 with the acceleration also estimated)
    assert np.linalg.norm(track.velocity_A - v) < (0.02 if order == 2 else 0.03)
    # Predicted 0.5 s ahead: within a centimetre of the truth (the acceleration's noise
    # grows as dt^2: 2.5 cm), and the covariance says so.
    x, P = track.propagated(track.time_s + 0.5)
    truth = np.array([0.3, 0.0, 0.4]) + v * (track.time_s + 0.5)
    assert np.linalg.norm(x[:3] - truth) < (0.01 if order == 2 else 0.025)
    assert 1e-6 < P[1, 1] < 1e-3


def test_association_keeps_kinds_apart_gates_a_jump_and_lets_unseen_tracks_die():
    tracker = MultiTargetTracker(TrackerOptions(confirm_hits=2, max_miss_s=0.3, memory_s=0.0,
                                                envelope_s=0.0))
    cov = np.eye(3) * 1e-6
    for i in range(5):
        t = 0.1 * i
        tracker.update(t, [Seen("men", np.array([0.3, 0.1 * t, 0.4]), cov),
                           Seen("do", np.array([0.3, 0.1 * t, 0.2]), cov)])
    assert tracker.kinds() == ["do", "men"]
    men = tracker.best("men")
    assert men.hits == 5
    # A men 20 cm away is another object (a decoy): a new, unconfirmed track.
    tracker.update(0.5, [Seen("men", np.array([0.3, 0.05, 0.4]), cov),
                         Seen("men", np.array([0.3, 0.25, 0.4]), cov)])
    assert tracker.best("men").track_id == men.track_id and tracker.best("men").hits == 6
    assert len([tr for tr in tracker.tracks if tr.kind == "men"]) == 2
    # The do is not seen again: its track dies after max_miss_s.
    tracker.update(0.7, [Seen("men", np.array([0.3, 0.07, 0.4]), cov)])
    assert "do" in tracker.kinds()
    tracker.update(0.9, [Seen("men", np.array([0.3, 0.09, 0.4]), cov)])
    assert "do" not in tracker.kinds()
    (p,) = tracker.predictions(1.0)
    assert isinstance(p, TargetPrediction) and p.kind == "men" and p.time_s == 1.0
    assert abs(p.velocity_A[1] - 0.1) < 0.02 and abs(p.position_A[1] - 0.1) < 0.005


def test_bad_tracker_options_are_refused():
    with pytest.raises(ConfigError, match="gate_m"):
        TrackerOptions(gate_m=-1.0).validate()
    with pytest.raises(ConfigError, match="model"):
        TrackerOptions(model="jerk").validate()


def test_a_sway_is_fitted_and_predicted_through_its_turn_a_straight_walk_is_not():
    """Centres of a 3 cm, 2.1 s sway at 20 Hz with 2 mm noise: the sine fit finds its
    frequency and predicts 0.45 s ahead (through the turn) within 4 mm, where the constant
    velocity Kalman track is centimetres off; a straight walk and a stop-and-go keep the
    Kalman prediction (the fit is refused)."""
    from shunjun_drake.tracking.periodic import fit_sway, usable

    rng = np.random.default_rng(1)
    omega, amp = 3.0, 0.03
    cov = np.eye(3) * 0.002 ** 2

    def sway(t):
        return np.array([0.3, amp * np.sin(omega * t), 0.4])

    errors = {}
    for use in (True, False):
        tracker = MultiTargetTracker(TrackerOptions(sway=use))
        errs = []
        for i in range(100):
            t = i * 0.05
            tracker.update(t, [Seen("men", sway(t) + rng.normal(0, 0.002, 3), cov)])
            if t > 3.0:
                p = tracker.best("men").predict(t + 0.45)
                errs.append(np.linalg.norm(p.position_A - sway(t + 0.45)))
        errors[use] = np.median(errs)
    assert errors[True] < 0.004 < 0.015 < errors[False], errors
    fit = tracker.best("men").sway()
    assert fit is None                          # the Kalman-only tracker has no sway model
    times = np.arange(60) * 0.05
    fit = fit_sway(times, [sway(t) + rng.normal(0, 0.002, 3) for t in times])
    assert fit.omega_rad_s == pytest.approx(omega, rel=0.02)
    assert fit.amplitude_m == pytest.approx(amp, abs=0.003)
    assert usable(fit, max_rms_m=0.004, min_periods=0.6, min_gain=2.0)
    walk = [np.array([0.3, 0.1 * t, 0.4]) + rng.normal(0, 0.002, 3) for t in times]
    assert not usable(fit_sway(times, walk), max_rms_m=0.004, min_periods=0.6, min_gain=2.0)
    stop_go = [np.array([0.3, 0.1 * min(t, 1.0) + 0.1 * max(t - 2.0, 0.0), 0.4])
               + rng.normal(0, 0.002, 3) for t in times]
    assert not usable(fit_sway(times, stop_go), max_rms_m=0.004, min_periods=0.6,
                      min_gain=2.0)
