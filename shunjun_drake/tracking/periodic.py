"""A sway's model: the target's recent centres fitted by one sine per axis, shared in frequency.

An opponent that sways, steps in and back or raises and lowers its guard moves
its targets back and forth: over a strike's lead (0.3-0.5 s) such a motion
turns, and a constant-velocity prediction runs on past the turn (the Kalman
track's memory and the envelope only bound how far). When the newest centres
of a track are explained by

    p(t) = c + a cos(w (t - t0)) + b sin(w (t - t0))      (c, a, b in R^3, one w)

to within the detector's noise, the fit predicts the turn. :func:`fit_sway`
finds w by variable projection: for each w of a grid the best c, a, b are a
linear least-squares fit (numpy: the normal equations of the whole grid at
once), and the best grid w is refined on a finer grid between its neighbours
(the residual is smooth in w near its minimum). The fit is used only when it
explains the motion (its RMS residual at most ``max_rms_m``), covers enough of
a period for w to be known (``min_periods`` of history), and explains it
markedly better than a straight line would (``min_gain``): a target that stops
and goes, or drifts, keeps the Kalman prediction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SwayFit:
    """A fitted sine per axis (SI units): p(t) = c + a cos(w (t - t0)) + b sin(w (t - t0))."""
    t0_s: float
    c: np.ndarray              # (3,) centre of the sway [m]
    a: np.ndarray              # (3,) cosine amplitudes [m]
    b: np.ndarray              # (3,) sine amplitudes [m]
    omega_rad_s: float
    rms_m: float               # RMS residual of the fit over its history [m]
    line_rms_m: float          # RMS residual of a straight line over the same history [m]
    span_s: float              # the history's length [s]

    def position(self, time_s: float) -> np.ndarray:
        phase = self.omega_rad_s * (float(time_s) - self.t0_s)
        return self.c + self.a * math.cos(phase) + self.b * math.sin(phase)

    def velocity(self, time_s: float) -> np.ndarray:
        w = self.omega_rad_s
        phase = w * (float(time_s) - self.t0_s)
        return w * (-self.a * math.sin(phase) + self.b * math.cos(phase))

    @property
    def period_s(self) -> float:
        return 2 * math.pi / self.omega_rad_s

    @property
    def amplitude_m(self) -> float:
        """The largest distance of the fitted motion from its centre [m]."""
        return float(np.sqrt(np.sum(self.a ** 2 + self.b ** 2)))


def _sse(omegas: np.ndarray, t: np.ndarray, y: np.ndarray):
    """(sums of squared residuals (G,), coefficients (G, 3, 3)) of the sine fits at each of
    `omegas` (G,): the normal equations of [1, cos wt, sin wt], solved for all at once."""
    wt = np.multiply.outer(omegas, t)                          # (G, N)
    M = np.stack([np.ones_like(wt), np.cos(wt), np.sin(wt)], axis=-1)   # (G, N, 3)
    A = np.einsum("gni,gnj->gij", M, M)
    B = np.einsum("gni,nk->gik", M, y)
    coef = np.linalg.solve(A + np.eye(3) * 1e-12, B)
    sse = float(np.sum(y * y)) - np.einsum("gik,gik->g", coef, B)
    return np.maximum(sse, 0.0), coef


def fit_sway(times_s, points, *, omega_min: float = 0.8, omega_max: float = 16.0,
             grid: int = 60) -> SwayFit | None:
    """The best sine (module docstring) through the centres `points` (N, 3) at `times_s`
    (N,), its frequency within [omega_min, omega_max] rad/s; None for fewer than 8 points
    or a history that does not move."""
    t = np.asarray(times_s, float)
    y = np.asarray(points, float).reshape(-1, 3)
    if len(t) < 8:
        return None
    t0 = float(t[-1])
    tau = t - t0
    line = np.column_stack([np.ones_like(tau), tau])
    coef_line, *_ = np.linalg.lstsq(line, y, rcond=None)
    r_line = y - line @ coef_line
    line_rms = float(np.sqrt(np.sum(r_line * r_line) / len(t)))
    if float(np.ptp(y, axis=0).max()) < 1e-6:
        return None
    omegas = np.geomspace(omega_min, omega_max, grid)
    best = int(np.argmin(_sse(omegas, tau, y)[0]))
    fine = np.linspace(omegas[max(best - 1, 0)], omegas[min(best + 1, grid - 1)], grid // 2)
    sse, coef = _sse(fine, tau, y)
    best = int(np.argmin(sse))
    c, a, b = coef[best]
    omega = float(fine[best])
    return SwayFit(t0, c.copy(), a.copy(), b.copy(), omega, math.sqrt(sse[best] / len(t)),
                   line_rms, float(t[-1] - t[0]))


def usable(fit: SwayFit | None, *, max_rms_m: float, min_periods: float,
           min_gain: float) -> bool:
    """Whether `fit` explains its history well enough to predict from (module docstring)."""
    return (fit is not None and fit.rms_m <= max_rms_m
            and fit.span_s >= min_periods * fit.period_s
            and fit.rms_m * min_gain <= fit.line_rms_m)
