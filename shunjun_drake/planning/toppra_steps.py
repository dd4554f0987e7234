"""toppra's TOPP-RA, its two passes run without the per-stage overhead.

`StagedTOPPRA` is `toppra.algorithm.TOPPRA`: the same constraints, the same solver
wrapper (the seidel LP), the same gridpoints. Its backward pass
(`compute_controllable_sets`: the controllable squared path speeds at each stage),
forward pass (`compute_parameterization`: the fastest controllable speed at each
stage) and their stage steps (`_one_step`, `_forward_step`) are toppra's, rewritten
on plain floats: they pose the very LPs toppra poses, with the same arguments,
clamp, retry and stop as toppra does and return (and record) the same values, bit
for bit, but make the LP objectives once per instance instead of at every stage
(and do not re-read the stage lengths or test arrays for NaN there). On a swing's
~100-stage problems that overhead was more than half of TOPP-RA's time; the LPs
are the rest.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import toppra.algorithm as algo
import toppra.exceptions
from toppra.algorithm import ParameterizationReturnCode
from toppra.constants import MAX_TRIES, SMALL, TINY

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

    def compute_parameterization(self, sd_start, sd_end, return_data=False):
        """toppra's: (path accelerations (N,), path speeds (N + 1,), auxiliary variables)
        from sd_start to sd_end, and K with return_data; (None, None, None[, K]) when
        the end speed is not controllable from the start, NaN speeds when the forward
        pass fails."""
        if sd_end < 0 or sd_start < 0:
            raise toppra.exceptions.BadInputVelocities(
                f"Negative path velocities: path velocities must be positive: "
                f"({sd_start}, {sd_end})")
        data = self._problem_data
        K = self.compute_controllable_sets(sd_end, sd_end)
        x_start = sd_start ** 2
        if (np.isnan(K).any() or x_start + SMALL < K[0, 0] or K[0, 1] + SMALL < x_start):
            if not np.isnan(K).any():
                data.K = K
            data.return_code = ParameterizationReturnCode.FailUncontrollable
            return (None, None, None, K) if return_data else (None, None, None)
        data.K = K
        sw = self.solver_wrapper
        N = sw.get_no_stages()
        deltas = np.asarray(sw.get_deltas(), float).tolist()
        k_lo, k_hi = K[:, 0].tolist(), K[:, 1].tolist()
        xs = [0.0] * (N + 1)
        xs[0] = x_start
        us = [0.0] * N
        v_vec = np.zeros((N, sw.get_no_vars() - 2))
        solve, g_forward = self._solve, self._g_forward
        tries, i = 0, 0
        sw.setup_solver()
        while i < self._N:
            x = xs[i]
            res = solve(i, None, g_forward[i], x, x, k_lo[i + 1], k_hi[i + 1])
            u = res[0]
            if math.isnan(u):
                # toppra's: the next stage's bounds are a hair infeasible; x a little less.
                if tries < MAX_TRIES:
                    xs[i] = max(x - TINY, 0.999 * x)
                    tries += 1
                    _log.debug("forward pass: x[%d] reduced to %g", i, xs[i])
                else:
                    xs[i + 1:] = [np.nan] * (N - i)
                    break
            else:
                tries = 0
                us[i] = u
                x_next = x + 2 * deltas[i] * u
                x_next = max(x_next - TINY, 0.9999 * x_next)
                xs[i + 1] = min(k_hi[i + 1], max(k_lo[i + 1], x_next))
                if len(res) > 2:
                    v_vec[i] = res[2:]
                i += 1
        sw.close_solver()
        sd_vec = np.sqrt(np.array(xs))
        sdd_vec = np.array(us)
        data.sd_vec, data.sdd_vec = sd_vec, np.copy(sdd_vec)
        data.return_code = (ParameterizationReturnCode.ErrUnknown if np.isnan(sd_vec).any()
                            else ParameterizationReturnCode.Ok)
        return (sdd_vec, sd_vec, v_vec, K) if return_data else (sdd_vec, sd_vec, v_vec)
