"""What the tracker says about a target at one time: the interface planning reads.

A :class:`TargetPrediction` is one target kind's predicted position in the arm
frame A at ``time_s`` (diagram time), its 3x3 covariance and its velocity. The
tracker (tracking/tracker.py) makes them from its tracks for any time asked
(the newest frame's, now, or a strike's contact); the planner aims at one and
the hit probability (planning/probability.py) reads its covariance. Plain data
on the ground floor of the package: it imports nothing of the project.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TargetPrediction:
    """One target kind at one time, in A (SI units: m, m^2, m/s, s)."""
    kind: str                   # "men", "kote", "do"
    position_A: np.ndarray      # (3,) predicted centre [m]
    covariance_A: np.ndarray    # (3, 3) its covariance [m^2]
    velocity_A: np.ndarray      # (3,) estimated velocity [m/s]
    time_s: float               # the time the prediction is for (diagram time) [s]

    @property
    def sigma_m(self) -> float:
        """The covariance's largest standard deviation [m]."""
        return float(np.sqrt(max(np.linalg.eigvalsh(self.covariance_A).max(), 0.0)))
