"""The likelihood the strike selector's ``most_likely`` choice ranks techniques by: plan
the strike at the target seen and estimate its hit probability (probability.py)."""

from __future__ import annotations

import dataclasses

import numpy as np

from shunjun_drake.planning.planner import try_plan_strike
from shunjun_drake.planning.probability import (
    ProbabilityOptions,
    StrikeUncertainty,
    hit_probability,
)
from shunjun_drake.planning.strike import PlannerOptions, StrikeRequest, Unreachable

#: Targets within this of one already ranked share its plan [m].
CACHE_RESOLUTION_M = 0.001
#: The cache is emptied when it holds more entries than this.
CACHE_SIZE = 64


class PlanLikelihood:
    """``likelihood(technique, target)``: P(valid hit) of the plan for `technique` at
    ``target.position_A`` (with ``target.covariance_A``, when it has one, as the target's
    covariance), 0 when the strike cannot be planned.

    Plans are cached by technique and target position (to CACHE_RESOLUTION_M): the
    selector ranks the same targets every period while they stand still.
    """

    def __init__(self, model, uncertainty: StrikeUncertainty, *, waypoints=None,
                 options: PlannerOptions | None = None,
                 probability_options: ProbabilityOptions | None = None):
        self._model = model
        self._uncertainty = uncertainty.validate()
        self._waypoints = waypoints
        self._options = options
        self._probability_options = (probability_options or ProbabilityOptions()).validate()
        self._cache: dict = {}

    def __call__(self, technique: str, target) -> float:
        p_A = np.asarray(target.position_A, float)
        cov = getattr(target, "covariance_A", None)
        key = (technique, tuple(np.round(p_A / CACHE_RESOLUTION_M).astype(int)),
               None if cov is None else np.asarray(cov, float).tobytes())
        if key not in self._cache:
            if len(self._cache) >= CACHE_SIZE:
                self._cache.clear()
            self._cache[key] = self._estimate(technique, p_A, cov)
        return self._cache[key]

    def _estimate(self, technique: str, p_A, cov) -> float:
        plan = try_plan_strike(StrikeRequest(technique, p_A.tolist()), model=self._model,
                               waypoints=self._waypoints, options=self._options)
        if isinstance(plan, Unreachable):
            return 0.0
        u = self._uncertainty
        if cov is not None:
            u = dataclasses.replace(u, target_covariance_A=np.asarray(cov, float))
        return hit_probability(self._model, plan, u, self._probability_options).valid
