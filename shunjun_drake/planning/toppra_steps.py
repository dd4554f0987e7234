"""toppra's TOPP-RA with its two stage steps done without the per-step overhead.

`StagedTOPPRA` is `toppra.algorithm.TOPPRA`: the same constraints, the same solver
wrapper (the seidel LP), the same passes (`compute_controllable_sets`,
`compute_parameterization`, their NaN checks, retries and clamps are toppra's own).
Only the backward pass (`compute_controllable_sets`: the controllable set of each
stage), its stage step `_one_step` and the forward pass's stage step `_forward_step`
(the fastest controllable velocity) are redone: they pose the very LPs toppra
poses, with the same arguments, clamp and stop as toppra does and return the same
values, but keep the objective vectors made once per instance instead of building
them (and re-reading the stage lengths, testing arrays for NaN) at every stage. On
a swing's ~100-stage problems that overhead was more than half of TOPP-RA's time;
the LPs were the rest.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import toppra.algorithm as algo

_log = logging.getLogger(__name__)


class StagedTOPPRA(algo.TOPPRA):
    """toppra's TOPPRA; stage steps with their LP objectives made once (see module)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        sw = self.solver_wrapper
        n_vars = sw.get_no_vars()
        # toppra's _one_step: maximise x (g = [1e-9, -1, 0...]) and minimise it (-g).
        self._g_upper = np.zeros(n_vars)
        self._g_upper[0], self._g_upper[1] = 1e-9, -1.0
        self._g_lower = -self._g_upper
        # toppra's _forward_step at stage i: g = [-2 delta_i, -1, 0...] (maximise x_{i+1}).
        deltas = np.asarray(sw.get_deltas(), float)
        self._g_forward = np.zeros((len(deltas), n_vars))
        self._g_forward[:, 0] = -2.0 * deltas
        self._g_forward[:, 1] = -1.0
        self._solve = sw.solve_stagewise_optim

    def compute_controllable_sets(self, sdmin, sdmax):
        """toppra's: K (N + 1, 2), the controllable squared path speeds at each gridpoint
        (back from [sdmin^2, sdmax^2] at the last), up to the first stage with none (NaN)."""
        if not 0 <= sdmin <= sdmax:
            raise ValueError(f"controllable sets need 0 <= sdmin <= sdmax, got {sdmin}, {sdmax}")
        N = self._N
        K = np.zeros((N + 1, 2))
        K[N] = lo, hi = sdmin ** 2, sdmax ** 2
        self.solver_wrapper.setup_solver()
        solve, g_upper, g_lower, nan = self._solve, self._g_upper, self._g_lower, np.nan
        for i in range(N - 1, -1, -1):
            x_upper = solve(i, None, g_upper, nan, nan, lo, hi)[1]
            x_lower = solve(i, None, g_lower, nan, nan, lo, hi)[1]
            K[i] = lo, hi = max(x_lower, 0.0), x_upper       # max keeps a NaN
            if math.isnan(lo) or math.isnan(hi):
                _log.debug("no controllable set at stage %d of %d", i, N + 1)
                return K
        self.solver_wrapper.close_solver()
        return K

    def _one_step(self, i, K_next):
        lo, hi = float(K_next[0]), float(K_next[1])
        if math.isnan(lo) or math.isnan(hi) or i < 0 or i > self._N:
            return np.array([np.nan, np.nan])
        x_upper = self._solve(i, None, self._g_upper, np.nan, np.nan, lo, hi)[1]
        x_lower = self._solve(i, None, self._g_lower, np.nan, np.nan, lo, hi)[1]
        return np.array([x_lower, x_upper])

    def _forward_step(self, i, x, K_next):
        if x is None or i < 0 or i > self._N or math.isnan(x):
            return np.array([np.nan, np.nan])
        return self._solve(i, None, self._g_forward[i], x, x, float(K_next[0]),
                           float(K_next[1]))
