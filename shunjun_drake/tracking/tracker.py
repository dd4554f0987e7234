"""Tracks of the opponent's targets across frames: association, birth, death, prediction.

Each frame's detections (ArmTargets: ``kind``, ``position_A``,
``covariance_A``) are matched to the tracks of their kind: a detection joins
the nearest track (Mahalanobis distance of the innovation) when it falls inside
the gate (both ``gate_sigma`` and ``gate_m``); otherwise it starts a new
track. A track is *confirmed* after ``confirm_hits`` measurements and dies
when unseen for ``max_miss_s``. A kind's *best* track is its confirmed track
with the most measurements (the rules' opponent has one target per kind; a
second track of a kind is a decoy or a mismatch the gate kept apart).

Predictions (:class:`TargetPrediction`) are made for any time: the newest
frame's, now, or the strike's planned contact; a track whose recent centres a
sine explains (a sway, an advance and retreat, the guard going up and down:
tracking/periodic.py) is predicted along it, others by its Kalman filter.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from shunjun_drake.config import check, spec
from shunjun_drake.tracking.kalman import ORDERS, KalmanTrack
from shunjun_drake.tracking.periodic import SwayFit, fit_sway, usable
from shunjun_drake.tracking.prediction import TargetPrediction


@dataclass
class TrackerOptions:
    """How targets are tracked (SI units)."""
    # Motion model: "velocity" (constant velocity) or "acceleration" (constant acceleration).
    model: str = field(default="velocity", metadata=spec(choices=tuple(ORDERS)))
    # Process noise spectral density of the model's highest derivative (the opponent's
    # changes of pace: a sway reversing at 30 cm/s over 0.2 s is about 1.5 m/s^2).
    process_noise: float = field(default=0.3, metadata=spec(1e-6, 100.0, lo_open=False))
    # The velocity's (acceleration's) memory: it decays over this time in the prediction, so
    # a sway that reverses is not extrapolated far past its end (0: constant) [s].
    memory_s: float = field(default=0.3, metadata=spec(0.0, 100.0, "s"))
    # A measurement is never believed better than this (calibration, frame timing) [m].
    floor_m: float = field(default=0.002, metadata=spec(0.0, 0.05, "m"))
    # The prior's velocity standard deviation, before a second frame [m/s].
    initial_speed_m_s: float = field(default=0.3, metadata=spec(0.0, 5.0, "m/s", lo_open=True))
    # Gate: a detection joins a track within this many standard deviations...
    gate_sigma: float = field(default=5.0, metadata=spec(1.0, 100.0))
    # ... and within this distance of its prediction [m].
    gate_m: float = field(default=0.06, metadata=spec(0.001, 1.0, "m"))
    # The opponent keeps to its ground: a prediction stays within the box its target went
    # through over the last envelope_s (once seen that long), widened by envelope_margin_m
    # (a sway's turn is not extrapolated beyond it; 0: no box) [s], [m].
    envelope_s: float = field(default=3.0, metadata=spec(0.0, 60.0, "s"))
    envelope_margin_m: float = field(default=0.01, metadata=spec(0.0, 1.0, "m"))
    # A target that sways (back and forth: sway, advance and retreat, the guard) is predicted
    # by the sine its last sway_window_s of centres fit (tracking/periodic.py) when the fit
    # is within sway_max_rms_m of them, spans sway_min_periods of its period and is
    # sway_min_gain times better than a straight line; otherwise by the Kalman filter.
    sway: bool = True
    sway_window_s: float = field(default=3.0, metadata=spec(0.5, 60.0, "s"))
    sway_max_rms_m: float = field(default=0.004, metadata=spec(1e-4, 0.1, "m"))
    sway_min_periods: float = field(default=0.6, metadata=spec(0.1, 10.0))
    sway_min_gain: float = field(default=2.0, metadata=spec(1.0, 100.0))
    # Measurements before a track is confirmed (predicted from).
    confirm_hits: int = field(default=2, metadata=spec(1, 100))
    # A track unseen this long dies [s].
    max_miss_s: float = field(default=0.5, metadata=spec(0.0, 10.0, "s", lo_open=True))

    def validate(self) -> "TrackerOptions":
        return check(self, "tracker options")


@dataclass
class Track:
    """One target's track, with the measured centres of the last envelope_s."""
    track_id: int
    kind: str
    filter: KalmanTrack
    last_seen_s: float
    confirmed: bool = False
    envelope_s: float = 0.0
    envelope_margin_m: float = 0.0
    history: list = field(default_factory=list)     # (time [s], centre (3,) [m])
    options: TrackerOptions | None = None           # the sway model's (None: no sway model)
    _sway: tuple = (None, None)                     # (newest history time, its SwayFit)

    @property
    def hits(self) -> int:
        return self.filter.updates

    def add(self, time_s: float, position_A) -> None:
        self.history.append((float(time_s), np.asarray(position_A, float)))
        keep = max(self.envelope_s, self.options.sway_window_s if self.options else 0.0)
        self.history = [h for h in self.history if h[0] >= time_s - keep]

    def envelope(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(lo, hi) of the box the prediction keeps to, or None before envelope_s of history."""
        if self.envelope_s <= 0 or not self.history:
            return None
        recent = [p for t, p in self.history if t >= self.history[-1][0] - self.envelope_s]
        span = self.history[-1][0] - next(t for t, _ in self.history
                                          if t >= self.history[-1][0] - self.envelope_s)
        if span < 0.5 * self.envelope_s:
            return None
        points = np.array(recent)
        return (points.min(axis=0) - self.envelope_margin_m,
                points.max(axis=0) + self.envelope_margin_m)

    def sway(self) -> SwayFit | None:
        """The sine that explains the last sway_window_s of centres, or None (the options'
        tests: tracking/periodic.py's usable)."""
        o = self.options
        if o is None or not o.sway or not self.history:
            return None
        newest = self.history[-1][0]
        if self._sway[0] != newest:
            recent = [(t, p) for t, p in self.history if t >= newest - o.sway_window_s]
            fit = fit_sway([t for t, _ in recent], [p for _, p in recent])
            ok = usable(fit, max_rms_m=o.sway_max_rms_m, min_periods=o.sway_min_periods,
                        min_gain=o.sway_min_gain)
            self._sway = (newest, fit if ok else None)
        return self._sway[1]

    def predict(self, time_s: float) -> TargetPrediction:
        """The target at time_s: on its sway when one explains it (the fit's residual and its
        drift over the lead added to the filter's covariance), else from the Kalman
        filter's newest estimate, kept to its envelope."""
        x, P = self.filter.propagated(time_s)
        fit = self.sway()
        if fit is not None:
            lead = max(float(time_s) - fit.t0_s, 0.0)
            spread = fit.rms_m ** 2 * (1.0 + lead * fit.omega_rad_s)
            cov = self.filter.P[:3, :3] + np.eye(3) * spread
            return TargetPrediction(self.kind, fit.position(time_s), cov,
                                    fit.velocity(time_s), float(time_s))
        p = x[:3].copy()
        box = self.envelope()
        if box is not None and time_s > self.filter.time_s:
            p = np.clip(p, *box)
        return TargetPrediction(self.kind, p, P[:3, :3].copy(), x[3:6].copy(), float(time_s))


class MultiTargetTracker:
    """The tracks of every target kind (see the module docstring)."""

    def __init__(self, options: TrackerOptions | None = None):
        self.options = (options or TrackerOptions()).validate()
        self.tracks: list[Track] = []
        self._ids = itertools.count(1)
        self.frames = 0

    def _new(self, time_s: float, target) -> Track:
        o = self.options
        f = KalmanTrack(time_s, target.position_A, target.covariance_A, order=ORDERS[o.model],
                        q=o.process_noise, initial_speed_m_s=o.initial_speed_m_s,
                        floor_m=o.floor_m, memory_s=o.memory_s)
        track = Track(next(self._ids), target.kind, f, time_s, o.confirm_hits <= 1,
                      o.envelope_s, o.envelope_margin_m, options=o)
        track.add(time_s, target.position_A)
        return track

    def update(self, time_s: float, targets) -> None:
        """Fuse one frame's detections (taken at time_s)."""
        o = self.options
        self.frames += 1
        for kind in sorted({t.kind for t in targets}):
            dets = [t for t in targets if t.kind == kind]
            tracks = [tr for tr in self.tracks if tr.kind == kind]
            pairs = []
            for i, tr in enumerate(tracks):
                x, P = tr.filter.propagated(time_s)
                for j, d in enumerate(dets):
                    y = np.asarray(d.position_A, float) - x[:3]
                    S = P[:3, :3] + tr.filter._noise(d.covariance_A)
                    m = float(np.sqrt(max(y @ np.linalg.solve(S, y), 0.0)))
                    if m <= o.gate_sigma and np.linalg.norm(y) <= o.gate_m:
                        pairs.append((m, i, j))
            used_t, used_d = set(), set()
            for _, i, j in sorted(pairs):      # greedy nearest: one target per kind in practice
                if i in used_t or j in used_d:
                    continue
                used_t.add(i)
                used_d.add(j)
                tr, d = tracks[i], dets[j]
                tr.filter.update(time_s, d.position_A, d.covariance_A)
                tr.last_seen_s = time_s
                tr.add(time_s, d.position_A)
                tr.confirmed = tr.confirmed or tr.hits >= o.confirm_hits
            self.tracks += [self._new(time_s, d) for j, d in enumerate(dets) if j not in used_d]
        self.tracks = [tr for tr in self.tracks if time_s - tr.last_seen_s <= o.max_miss_s]

    def best(self, kind: str) -> Track | None:
        """The kind's confirmed track with the most measurements (newest on a tie), or None."""
        tracks = [tr for tr in self.tracks if tr.kind == kind and tr.confirmed]
        return max(tracks, key=lambda tr: (tr.hits, tr.last_seen_s), default=None)

    def kinds(self) -> list[str]:
        return sorted({tr.kind for tr in self.tracks if tr.confirmed})

    def predictions(self, time_s: float) -> list[TargetPrediction]:
        """Every kind's best track predicted to time_s."""
        return [self.best(k).predict(time_s) for k in self.kinds()]
