"""Compiled (numba) evaluation of `spline.HermiteSpline` at many times, and its exact
extremes.

The planner evaluates its timed swings at thousands of samples per plan (the path,
limit, contact and depth checks); numpy's gathers of the piece coefficients and its
temporaries cost more than the arithmetic. This loop finds each time's piece as
numpy.searchsorted does and evaluates the same polynomial expressions in the same
order (the same floats as the numpy expressions it replaces); `hermite_extremes` does
the same for the limit check's per-piece extremes. ``cache=True`` keeps
the machine code in ``__pycache__``.
"""

import math

import numba
import numpy as np


@numba.njit(cache=True)
def hermite_eval(t, c0, c1, c2, c3, ts, order):
    """(len(ts), n) values of the order-th derivative (0, 1, 2) of the piecewise cubic
    c0 + c1 tau + c2 tau^2 + c3 tau^3 (tau = time - t[i] on piece i; c* (len(t) - 1, n)) at
    times ts, each clipped to [t[0], t[-1]]; a time on a break is on the piece after it
    (the last piece at the end)."""
    m = ts.shape[0]
    n = c0.shape[1]
    last = t.shape[0] - 2
    out = np.empty((m, n))
    for k in range(m):
        x = min(max(ts[k], t[0]), t[-1])
        i = np.searchsorted(t, x, side="right") - 1
        i = min(max(i, 0), last)
        tau = x - t[i]
        for j in range(n):
            if order == 0:
                out[k, j] = c0[i, j] + tau * (c1[i, j] + tau * (c2[i, j] + tau * c3[i, j]))
            elif order == 1:
                out[k, j] = c1[i, j] + tau * (2.0 * c2[i, j] + 3.0 * tau * c3[i, j])
            else:
                out[k, j] = 2.0 * c2[i, j] + 6.0 * tau * c3[i, j]
    return out


@numba.njit(cache=True)
def hermite_extremes(t, c0, c1, c2, c3, q, qd, zero, linear_relative):
    """Exact per-column (min q, max q, max |qd|, max |qdd|) of the piecewise cubic (its
    knots q, qd (len(t), n)): `spline.HermiteSpline.extremes`' expressions, piece
    by piece, in the same order (the same floats). A piece's stationary points are the
    roots of c1 + 2 c2 tau + 3 c3 tau^2 inside it; a quadratic coefficient below
    linear_relative of the others counts as none, one below `zero` as zero."""
    N = c0.shape[0]
    n = c0.shape[1]
    qmin = np.empty(n)
    qmax = np.empty(n)
    vel = np.zeros(n)
    acc = np.zeros(n)
    for j in range(n):
        qmin[j] = q[0, j]
        qmax[j] = q[0, j]
        for i in range(N + 1):
            qmin[j] = min(qmin[j], q[i, j])
            qmax[j] = max(qmax[j], q[i, j])
            v = abs(qd[i, j])
            if v > vel[j]:
                vel[j] = v
    for i in range(N):
        h = t[i + 1] - t[i]
        for j in range(n):
            a0, a1, a2, a3 = c0[i, j], c1[i, j], c2[i, j], c3[i, j]
            a = max(abs(2 * a2), abs(2 * a2 + 6 * a3 * h))
            if a > acc[j]:
                acc[j] = a
            if abs(a3) > zero:
                tv = -a2 / (3 * a3)
                if tv > 0 and tv < h:
                    v = abs(a1 + tv * (2 * a2 + 3 * tv * a3))
                    if v > vel[j]:
                        vel[j] = v
            A, B, C = 3 * a3, 2 * a2, a1
            disc = math.sqrt(max(B * B - 4 * A * C, 0.0))
            lin = -C / B if abs(B) > zero else -1.0
            quad = abs(A) > linear_relative * (abs(B) + abs(C) + zero)
            for sgn in (1.0, -1.0):
                r = (-B + sgn * disc) / (2 * A) if quad else lin
                if r > 0 and r < h and math.isfinite(r):
                    val = a0 + r * (a1 + r * (a2 + r * a3))
                    if val < qmin[j]:
                        qmin[j] = val
                    if val > qmax[j]:
                        qmax[j] = val
    return qmin, qmax, vel, acc
