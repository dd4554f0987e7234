"""The timed swing as a piecewise cubic Hermite spline evaluated in numpy, and its samples.

TOPP-RA's output, the bang-bang swing and the time scalings and offsets of them
are all exactly such a spline; `HermiteSpline` holds it as knot arrays, finds its
exact extremes per piece for the limit check, and stands in for a Drake
PiecewisePolynomial where the planner reads one. `sample_times` is the dense
sampling the limit and collision checks share.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.planning.spline_kernels import hermite_eval, hermite_extremes

#: A polynomial coefficient below this counts as zero (guards the divisions that
#: find a piece's stationary points).
ZERO_COEFFICIENT = 1e-300
#: A stationary-point equation is solved as linear where its quadratic coefficient is
#: below this fraction of the others.
LINEAR_RELATIVE = 1e-12
#: `sample_times(with_breaks=True)` samples this far either side of every break [s].
BREAK_SIDE_S = 1e-9


class HermiteSpline:
    """A piecewise cubic Hermite q(t) held as knot arrays, evaluated in numpy.

    The timed swing is exactly this (TOPP-RA's output, the bang-bang swing, time
    scalings and offsets of them), and its limits are checked exactly per piece,
    so the planner builds a Drake PiecewisePolynomial only once, for the output.
    Quacks like a PiecewisePolynomial where the planner needs it (value,
    vector_values, derivative(n).value, start/end_time, get_segment_times).
    """

    def __init__(self, breaks, q, qd):
        self.t = np.asarray(breaks, float)            # (N,)
        self.q = np.asarray(q, float)                 # (N, n)
        self.qd = np.asarray(qd, float)               # (N, n)
        self._coefficients = None                     # made at the first evaluation

    @property
    def _c(self):
        """(c0, c1, c2, c3) of each piece: q = c0 + c1 tau + c2 tau^2 + c3 tau^3, tau =
        t - t_i (made once, when first needed: many splines are only sliced or offset)."""
        if self._coefficients is None:
            h = self._h
            p0, p1, m0, m1 = self.q[:-1], self.q[1:], self.qd[:-1], self.qd[1:]
            self._coefficients = (p0, m0, (3 * (p1 - p0) / h - 2 * m0 - m1) / h,
                                  (2 * (p0 - p1) / h + m0 + m1) / (h * h))
        return self._coefficients

    @property
    def _h(self):
        return np.diff(self.t)[:, None]

    @classmethod
    def from_trajectory(cls, traj) -> "HermiteSpline":
        """A (C1, piecewise cubic) PiecewisePolynomial as knots; exact for such curves."""
        if isinstance(traj, cls):
            return traj
        b = np.asarray(traj.get_segment_times(), float)
        return cls(b, traj.vector_values(b).T, traj.derivative(1).vector_values(b).T)

    def to_piecewise_polynomial(self) -> PiecewisePolynomial:
        return PiecewisePolynomial.CubicHermite(self.t, self.q.T, self.qd.T)

    # --- PiecewisePolynomial-like access ------------------------------------
    def start_time(self) -> float:
        return float(self.t[0])

    def end_time(self) -> float:
        return float(self.t[-1])

    def get_segment_times(self):
        return list(self.t)

    def rows(self) -> int:
        return self.q.shape[1]

    def eval(self, ts, order: int = 0) -> np.ndarray:
        """(len(ts), n) values of the order-th derivative (0, 1, 2) at times ts."""
        if order not in (0, 1, 2):
            raise ValueError(f"derivative order {order} of a cubic; valid orders are 0, 1, 2")
        return self.eval_all(ts, orders=(order,))[0]

    def eval_all(self, ts, orders=(0, 1, 2)) -> list[np.ndarray]:
        """[(len(ts), n) values of each derivative in orders] at times ts
        (`spline_kernels.hermite_eval`)."""
        ts = np.ascontiguousarray(np.atleast_1d(np.asarray(ts, float)))
        return [hermite_eval(self.t, *self._c, ts, order) for order in orders]

    def vector_values(self, ts) -> np.ndarray:
        return self.eval(ts).T

    def value(self, t) -> np.ndarray:
        return self.eval([t]).T

    def derivative(self, order: int = 1) -> "_HermiteDerivative":
        return _HermiteDerivative(self, order)

    # --- transformations ------------------------------------------------------
    def offset(self, offsets) -> "HermiteSpline":
        return HermiteSpline(self.t, self.q + np.asarray(offsets, float), self.qd)

    def time_scaled(self, k: float) -> "HermiteSpline":
        return HermiteSpline(self.t[0] + (self.t - self.t[0]) * k, self.q, self.qd / k)

    # --- exact extremes -----------------------------------------------------------
    def extremes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Exact per-joint (min q, max q, max |qd|, max |qdd|) over the whole curve: the
        knots, each piece's interior stationary points (roots of c1 + 2 c2 tau + 3 c3
        tau^2) and its largest speed (where qdd = 0); q'' is linear in a piece, so its
        extremes are at the ends (`spline_kernels.hermite_extremes`)."""
        return hermite_extremes(self.t, *self._c, self.q, self.qd, ZERO_COEFFICIENT,
                                LINEAR_RELATIVE)


class _HermiteDerivative:
    def __init__(self, spline: HermiteSpline, order: int):
        self._s, self._k = spline, order

    def value(self, t) -> np.ndarray:
        return self._s.eval([t], self._k).T

    def vector_values(self, ts) -> np.ndarray:
        return self._s.eval(ts, self._k).T


def sample_times(traj, dt_s: float, with_breaks: bool = False) -> np.ndarray:
    """Times every dt_s (at most) over traj, ends included; with_breaks, also every break
    and both sides of it [s]."""
    n = max(2, int(math.ceil((traj.end_time() - traj.start_time()) / dt_s)) + 1)
    t = np.linspace(traj.start_time(), traj.end_time(), n)
    if with_breaks:
        # A piecewise cubic's acceleration is linear in each piece: its extremes
        # sit at the breaks, approached from either side.
        b = np.asarray(traj.get_segment_times())
        t = np.unique(np.concatenate([t, b, np.clip(b - BREAK_SIDE_S, b[0], b[-1]),
                                      np.clip(b + BREAK_SIDE_S, b[0], b[-1])]))
    return t
