"""HermiteSpline's exact extremes (the limit check's per-piece bounds) against a dense
sampling of the same curve."""

import numpy as np

from shunjun_drake.planning.spline import HermiteSpline


def test_extremes_are_the_curves_own():
    rng = np.random.default_rng(7)
    for _ in range(20):
        n = int(rng.integers(2, 12))
        spline = HermiteSpline(np.cumsum(rng.uniform(0.01, 0.2, n)), rng.normal(size=(n, 5)),
                               rng.normal(scale=5.0, size=(n, 5)))
        qmin, qmax, vmax, amax = spline.extremes()
        t = np.linspace(spline.start_time(), spline.end_time(), 20001)
        # Both sides of every break (q'' jumps there).
        q, qd, qdd = spline.eval_all(np.concatenate([t, spline.t, spline.t[1:] - 1e-12]))
        # Never exceeded by the curve, and reached by it (to the sampling's resolution).
        for exact, lo_or_hi, sign in ((qmin, q.min(axis=0), -1), (qmax, q.max(axis=0), 1),
                                      (vmax, np.abs(qd).max(axis=0), 1),
                                      (amax, np.abs(qdd).max(axis=0), 1)):
            assert np.all(sign * (exact - lo_or_hi) >= -1e-9)
            np.testing.assert_allclose(exact, lo_or_hi, rtol=1e-4, atol=1e-6)
