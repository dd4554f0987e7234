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
frame's, now, or the strike's planned contact.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from shunjun_drake.config import check, spec
from shunjun_drake.tracking.kalman import ORDERS, KalmanTrack
from shunjun_drake.tracking.prediction import TargetPrediction


@dataclass
class TrackerOptions:
    """How targets are tracked (SI units)."""
    # Motion model: "velocity" (constant velocity) or "acceleration" (constant acceleration).
    model: str = field(default="velocity", metadata=spec(choices=tuple(ORDERS)))
    # Process noise spectral density of the model's highest derivative (the opponent's
    # changes of pace: a sway reversing at 30 cm/s over 0.2 s is about 1.5 m/s^2).
    process_noise: float = field(default=0.3, metadata=spec(1e-6, 100.0, lo_open=False))
    # A measurement is never believed better than this (calibration, frame timing) [m].
    floor_m: float = field(default=0.002, metadata=spec(0.0, 0.05, "m"))
    # The prior's velocity standard deviation, before a second frame [m/s].
    initial_speed_m_s: float = field(default=0.3, metadata=spec(0.0, 5.0, "m/s", lo_open=True))
    # Gate: a detection joins a track within this many standard deviations...
    gate_sigma: float = field(default=5.0, metadata=spec(1.0, 100.0))
    # ... and within this distance of its prediction [m].
    gate_m: float = field(default=0.06, metadata=spec(0.001, 1.0, "m"))
    # Measurements before a track is confirmed (predicted from).
    confirm_hits: int = field(default=2, metadata=spec(1, 100))
    # A track unseen this long dies [s].
    max_miss_s: float = field(default=0.5, metadata=spec(0.0, 10.0, "s", lo_open=True))

    def validate(self) -> "TrackerOptions":
        return check(self, "tracker options")


@dataclass
class Track:
    """One target's track."""
    track_id: int
    kind: str
    filter: KalmanTrack
    last_seen_s: float
    confirmed: bool = False

    @property
    def hits(self) -> int:
        return self.filter.updates

    def predict(self, time_s: float) -> TargetPrediction:
        """The target at time_s, from this track's newest estimate."""
        x, P = self.filter.propagated(time_s)
        return TargetPrediction(self.kind, x[:3].copy(), P[:3, :3].copy(), x[3:6].copy(),
                                float(time_s))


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
                        floor_m=o.floor_m)
        return Track(next(self._ids), target.kind, f, time_s, o.confirm_hits <= 1)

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
