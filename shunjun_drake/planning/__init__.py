"""The strike planner: IK for the strike posture, the swing's path and timing under the
servos' limits, its certification and collision check, and the StrikePlanner system.

Modules, from the bottom up: techniques, waypoints (data); kernels, broad_phase,
model (the planning world); ik_problem, ik (the strike posture); path, spline, timing,
certify, collision, seen, hidden_risk (the swing); through (the strike through the target at a set
tip speed, and its follow-through); impact (a thrust's effective mass at the contact and
the contact speed that keeps its peak force in bounds); windups, strike, planner (a
plan); system (the
StrikePlanner); show (plots and Meshcat); seeds (the stored IK seeds); probability,
probability_kernels (a plan's P(valid hit) under the calibration's, the target's and the
prediction's covariance), likelihood (the selector's ranking by it).
"""

from shunjun_drake.planning.certify import LimitReport, certify, deepest_penetration, limit_report
from shunjun_drake.planning.collision import PathCollisionError, check_collisions
from shunjun_drake.planning.ik import IkFailure, StrikePosture, solve_strike_posture
from shunjun_drake.planning.ik_problem import IkOptions
from shunjun_drake.planning.likelihood import PlanLikelihood
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.path import bangbang_time, make_path, rest_to_rest_bound, swing_path
from shunjun_drake.planning.planner import plan_strike, try_plan_strike, warm_up
from shunjun_drake.planning.probability import (
    HitProbability,
    ProbabilityOptions,
    StrikeUncertainty,
    attach_probability,
    hit_probability,
)
from shunjun_drake.planning.seen import check_seen_obstacles
from shunjun_drake.planning.spline import HermiteSpline
from shunjun_drake.planning.strike import (
    InvalidTargetError,
    PlannerOptions,
    StrikePlan,
    StrikeRequest,
    StrikeUnreachableError,
    Unreachable,
)
from shunjun_drake.planning.system import PlannerStatus, StrikePlanner
from shunjun_drake.planning.timing import (
    DrakeToppraParametrizer,
    InfeasibleTimingError,
    TimeParametrizer,
    ToppraParametrizer,
)
from shunjun_drake.planning.waypoints import WaypointSet, load_waypoints

__all__ = [
    "DrakeToppraParametrizer", "HermiteSpline", "HitProbability", "IkFailure", "IkOptions",
    "InfeasibleTimingError", "InvalidTargetError", "LimitReport", "PathCollisionError",
    "PlanLikelihood", "PlannerOptions", "PlannerStatus", "PlanningModel", "ProbabilityOptions",
    "StrikePlan", "StrikePlanner", "StrikePosture", "StrikeRequest", "StrikeUncertainty",
    "StrikeUnreachableError", "TimeParametrizer", "ToppraParametrizer", "Unreachable",
    "WaypointSet", "attach_probability", "bangbang_time", "certify", "check_collisions",
    "check_seen_obstacles", "deepest_penetration", "hit_probability", "limit_report",
    "load_waypoints", "make_path", "plan_strike", "rest_to_rest_bound", "solve_strike_posture",
    "swing_path", "try_plan_strike", "warm_up",
]
