"""Compiled (numba) evaluation of `spline.HermiteSpline` at many times.

The planner evaluates its timed swings at thousands of samples per plan (the path,
limit, contact and depth checks); numpy's gathers of the piece coefficients and its
temporaries cost more than the arithmetic. This loop finds each time's piece as
numpy.searchsorted does and evaluates the same polynomial expressions in the same
order (the same floats as the numpy expressions it replaces). ``cache=True`` keeps
the machine code in ``__pycache__``.
"""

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
