"""The swing against where the opponent's unseen shinai may be: the share of the model's
hidden sticks (geometry.HiddenSticks in A, perception/hidden.py) it meets.

Every stick is equally likely to be the shinai, so the share the swing's arm meets is
its chance of a foul on it; the planner refuses a swing whose share is more than
PlannerOptions.max_hidden_risk. The arm is its capsules (seen.arm_capsules: every
``POINT_STRIDE``-th sample point), every ``CHECK_DT_S``, each point's radius grown by
half the farthest it moves to a neighbouring sample and half the points' spacing, so a
stick the swing passes between samples is met too.
"""

from __future__ import annotations

import numpy as np

from shunjun_drake.planning.kernels import sticks_met
from shunjun_drake.planning.opponent_path import OpponentPath
from shunjun_drake.planning.seen import (
    POINT_SPACING_M,
    arm_capsules,
    sample_slack,
    swept_points,
)

#: Spacing of the swing's samples [s].
CHECK_DT_S = 0.005
#: Every this many-th point of the arm's capsules is used.
POINT_STRIDE = 3


def hidden_risk(model, traj, *, clearance_m: float = 0.0,
                opponent_path: OpponentPath | None = None) -> float:
    """The share (0-1) of model.hidden_sticks the swing traj (true angles) comes within
    clearance_m of (0 without sticks); with `opponent_path` the sticks move with it."""
    sticks = model.hidden_sticks
    if sticks is None or not len(sticks.ends):
        return 0.0
    _, X = swept_points(model, traj, CHECK_DT_S, opponent_path, POINT_STRIDE)   # (N, P, 3)
    radius = arm_capsules(model)[2][::POINT_STRIDE]
    radii = radius[None, :] + sample_slack(X) + 0.5 * (POINT_STRIDE - 1) * POINT_SPACING_M
    return float(sticks_met_by(sticks, X.reshape(-1, 3), radii.reshape(-1), clearance_m).mean())


def sticks_met_by(sticks, points, radii, clearance_m: float = 0.0) -> np.ndarray:
    """(K,) bool: the sticks some point (M, 3) of radius radii (M,) comes within
    clearance_m of (the points outside the sticks' bounding sphere left out first)."""
    a = np.asarray(sticks.starts, float).reshape(-1, 3)
    b = np.asarray(sticks.ends, float).reshape(-1, 3)
    if not len(a):
        return np.zeros(0, bool)
    P = np.asarray(points, float).reshape(-1, 3)
    r = np.asarray(radii, float).reshape(-1)
    tips = np.concatenate([a, b])
    centre = 0.5 * (tips.min(axis=0) + tips.max(axis=0))
    reach = float(np.linalg.norm(tips - centre, axis=1).max()) + sticks.radius_m + clearance_m
    near = np.linalg.norm(P - centre, axis=1) - r <= reach
    return sticks_met(a, b, float(sticks.radius_m), np.ascontiguousarray(P[near]),
                      np.ascontiguousarray(r[near]), float(clearance_m))
