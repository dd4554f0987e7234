"""Where a moving opponent is predicted while a strike runs, for the path checks.

A plan against a moving opponent is made in a model whose opponent stands where the
tracks predict it at the contact (planning/moving.py). Before the contact (the wind-up)
and after it (the follow-through, the way home) the opponent is elsewhere: a swing
clear of it at the contact can pass through where its shinai is 0.3 s earlier.
An :class:`OpponentPath` is the opponent's predicted translation in A from the
model's placement at each time of the plan; the path checks (collision.py, seen.py)
judge each sample of the swing against the opponent moved there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OpponentPath:
    """The opponent's translation [m] in A from where the model places it, at plan times
    [s] (from the plan's start): linear between the times, held beyond them."""
    times_s: np.ndarray         # (K,), increasing
    shift_A: np.ndarray         # (K, 3)

    def __post_init__(self):
        t, s = np.asarray(self.times_s, float), np.asarray(self.shift_A, float)
        if t.ndim != 1 or s.shape != (len(t), 3) or not len(t):
            raise ValueError(f"an OpponentPath needs K times and K x 3 shifts; got "
                             f"{t.shape} and {s.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(s)) and np.all(np.diff(t) > 0)):
            raise ValueError("an OpponentPath's times must increase and be finite, its "
                             "shifts finite")
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "shift_A", s)

    def at(self, taus) -> np.ndarray:
        """The translation at each of the plan times taus [s]: (len(taus), 3) [m]."""
        taus = np.asarray(taus, float)
        return np.column_stack([np.interp(taus, self.times_s, self.shift_A[:, k])
                                for k in range(3)])

    def mirrored(self, about_s: float) -> OpponentPath:
        """The path seen by a motion run backwards about `about_s`: its value at tau is
        this path's at 2 about_s - tau (a strike's way home retraces its approach)."""
        return OpponentPath((2 * about_s - self.times_s)[::-1], self.shift_A[::-1])

    def still(self, tol_m: float = 1e-6) -> bool:
        """Whether the opponent does not move from the model's placement."""
        return bool(np.all(np.abs(self.shift_A) <= tol_m))
