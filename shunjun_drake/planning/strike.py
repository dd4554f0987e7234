"""What goes into the strike planner and what comes out: the request, the options, the
plan or the typed reason there is none, and the planner's errors.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.config import spec
from shunjun_drake.errors import ConfigError, UnreachableTargetError
from shunjun_drake.hits import MAX_CONTACT_FORCE_N
from shunjun_drake.planning.ik import StrikePosture
from shunjun_drake.planning.ik_problem import IkOptions
from shunjun_drake.planning.spline import HermiteSpline
from shunjun_drake.planning.techniques import check_technique
from shunjun_drake.robot import RobotParams


class InvalidTargetError(ConfigError):
    """A strike request's target is NaN, behind the robot or inside it."""


@dataclass
class StrikeRequest:
    """Strike `technique` at target_A (arm frame A, m); a new `request_id` starts a plan."""
    technique: str = "men"
    # The default opponent's men centre [m].
    target_A: list[float] = field(default_factory=lambda: [0.0, -0.08, 0.405])
    # "front" | "right" | "left", or "" for the technique's preferred sides in order.
    side: str = ""
    request_id: int = 0
    # The detector's covariance of target_A (3 x 3) [m^2], or empty: not known (the
    # planner's hit probability then takes its own, planning/probability.py).
    covariance_A: list = field(default_factory=list)


@dataclass
class PlannerOptions:
    """How plans are made (SI units)."""
    ik: IkOptions = field(default_factory=IkOptions)
    # Plan to this fraction of each joint's limits (the dense check is at 1.0).
    limit_fraction: float = 0.999
    # Sample spacing of the dense limit check (plus every break, both sides) [s].
    check_dt_s: float = 2e-3
    # Hold the strike posture this long on the target [s] (the hit monitor samples every 4 ms).
    dwell_s: float = 0.03
    # Path geometries timed in turn (path.py): "overlap" (the segments of
    # "synchronized" blended, each started before the one before it ends: the joints
    # pass the wind-up without stopping), "through" (shape-preserving cubic through the
    # postures: joints that do not reverse at the wind-up pass it without stopping) and
    # "synchronized" (every joint's rest-to-rest bang-bang profile, synchronised per
    # segment, the last segment straight: toppra on it reaches the bound).
    geometries: tuple = ("overlap", "through", "synchronized")
    # Accept a timing whose time to contact is within this of the rest-to-rest bound.
    max_contact_ratio: float = 1.05
    # Clearance kept along the swing from everything but the struck target [m].
    path_clearance_m: float = 0.001
    # Nearest a target may be to the shoulder [m] (inside that is the robot itself).
    min_target_distance_m: float = 0.12
    # Refuse a swing whose valid part goes deeper into the target than the aimed
    # depth (IkOptions.depth_m) plus this [m]: the strike lands, it does not pass
    # through the target on the way (the simulated contact would stop it short).
    max_overshoot_m: float = 0.004
    # The shinai's tip meets the target at this speed, moving along the technique's
    # direction (through.py): the swing goes on through the strike posture and stops
    # beyond it. 1.5 m/s is a blow a referee sees as a strike; 0 is the rest-to-rest
    # touch (the swing stops at the strike posture) [m/s].
    contact_speed_m_s: float = field(default=1.5, metadata=spec(0.0, 5.0, "m/s"))
    # The hardest contact the arm may make (hits.MAX_CONTACT_FORCE_N) [N]: a thrust's
    # contact speed is capped so that its predicted peak force (impact.py: the arm's
    # effective mass at the contact) is at most contact_force_margin of it. In a
    # closed-loop bout the controller's model and the perceived target have the servos
    # meet the men faster than planned (o2-p0-s0 of the family sweep: 0.49 m/s for
    # 0.41 planned, 99.6 N for 90 predicted): the margin leaves room for that.
    max_contact_force_n: float = field(default=MAX_CONTACT_FORCE_N,
                                       metadata=spec(1.0, 1e4, "N"))
    contact_force_margin: float = field(default=0.8, metadata=spec(0.1, 1.0))
    # The thrust's impact model, peak force sqrt(k m) (v + v0) at contact speed v with
    # effective mass m: the upper envelope of 130 simulated thrusts (SAP contact, the
    # simulated servos; m 0.33-1.16 kg, v 0.2-1.07 m/s, peaks 24-128 N; none above it,
    # median 5.5 N below) [N/m] and [m/s].
    impact_stiffness_n_m: float = field(default=13230.0, metadata=spec(1.0, 1e7, "N/m"))
    impact_speed_offset_m_s: float = field(default=0.581, metadata=spec(0.0, 5.0, "m/s"))
    # The follow-through beyond the strike posture takes the valid part at most this
    # deep into the target (the target stops the shinai at its surface; the servos
    # press on toward it) [m].
    max_penetration_m: float = field(default=0.05, metadata=spec(0.0, 0.1, "m"))
    # How the obstacles the camera saw (when given) meet the model's opponent parts:
    # "add" (the boxes the fitted model does not explain are checked besides the model)
    # or "replace" (every box is checked, the model's opponent parts are not); seen.py.
    seen_obstacles: str = "add"
    # What the shinai may meet past the strike posture: the whole "opponent" (the target
    # stops it first) or the "target" alone (an opponent known only as measured: a
    # shinai pressed on past a short kote slides off it into the tsuba or forearm
    # beside it). A follow-through that would meet more is shortened
    # (planner.FOLLOW_THROUGH_SCALES; the contact speed comes down with it).
    follow_through_meets: str = "opponent"
    # The follow-through takes the valid part at most this fraction of the target's
    # radius (a box's half width) into it, within max_penetration_m (0: no such bound):
    # the shinai pressed deep through a small kote slides off it (and the contact
    # speed comes down with the shorter follow-through).
    max_penetration_of_radius: float = field(default=0.0, metadata=spec(0.0, 10.0))
    # A swing may meet at most this share of the sticks where the opponent's unseen
    # shinai may be (the model's hidden_sticks, all equally likely: the chance it meets
    # the shinai; hidden_risk.py). A low guard out of the image leaves a do strike
    # meeting ~46 % of them (its wrist and forearm under the kote; the real shinai: a
    # foul), a men or tsuki 10-15 %.
    max_hidden_risk: float = field(default=0.25, metadata=spec(0.0, 1.0))
    # A request whose target lies within this of the model's own centre of that target
    # (a surveyed opponent's: scene/measured.py) is aimed at the model's centre [m]: the
    # survey, made with our arm out of the camera's view, is steadier than one frame of
    # the bout, in which the arm hides part of the target (member 2's do, seen 4 mm off
    # along a swing's normal with no follow-through to make up for it: 3 misses in a
    # bout). 0: the request's target as given. Farther off, the opponent has moved.
    survey_aim_m: float = field(default=0.0, metadata=spec(0.0, 0.5, "m"))


@dataclass
class StrikePlan:
    """A checked strike: servo angles over time, starting at t = 0 at home.

    ``trajectory`` is given as a PiecewisePolynomial or as the planner's HermiteSpline
    (the same cubic Hermite knots); a spline's PiecewisePolynomial is built at the first
    read of ``trajectory`` (~2 ms for a swing's ~400 knots), and `servo_angles` reads
    the spline itself, so a plan that is only streamed never builds one.
    """
    request: StrikeRequest
    side: str
    trajectory: PiecewisePolynomial       # servo angles [rad] (5 x 1) over [0, duration]
    contact_time_s: float                 # first touch of the target in the model [s]
    strike_time_s: float                  # the strike posture reached (at speed) [s]
    duration_s: float
    postures_servo: np.ndarray            # home, wind-up, strike (rows) [rad]
    posture: StrikePosture
    figures: dict = field(default_factory=dict)

    def servo_angles(self, tau: float) -> np.ndarray:
        """The servo angles at tau into the plan [rad] (5,)."""
        swing = self.__dict__.get("_swing")
        source = swing if swing is not None else self.trajectory
        return np.asarray(source.value(tau)).ravel()

    def servo_angles_at(self, taus) -> np.ndarray:
        """The servo angles at each of the times taus into the plan [rad] (len(taus), 5):
        from the planner's spline when the plan has one (no PiecewisePolynomial built)."""
        swing = self.__dict__.get("_swing")
        source = swing if swing is not None else self.trajectory
        return np.asarray(source.vector_values(np.asarray(taus, float))).T


def _get_trajectory(plan: StrikePlan) -> PiecewisePolynomial:
    if plan.__dict__.get("_trajectory") is None:
        plan._trajectory = plan._swing.to_piecewise_polynomial()
    return plan._trajectory


def _set_trajectory(plan: StrikePlan, trajectory) -> None:
    if isinstance(trajectory, HermiteSpline):
        plan._swing, plan._trajectory = trajectory, None
    else:
        plan._swing, plan._trajectory = None, trajectory


# After the dataclass is made (a property in the class body would be taken for the
# field's default): the generated __init__, replace and copies go through it.
StrikePlan.trajectory = property(_get_trajectory, _set_trajectory,
                                 doc="Servo angles [rad] (5 x 1) over [0, duration].")


@dataclass
class Unreachable:
    """No plan: why, in words and as a reason code (out_of_reach | orientation |
    collision | limits | uncertain: a moving target predicted too loosely), with the
    solver's infeasible constraints."""
    request: StrikeRequest
    reason: str
    message: str
    infeasible_constraints: list[str] = field(default_factory=list)
    failures: list = field(default_factory=list)

    def error(self) -> "StrikeUnreachableError":
        return StrikeUnreachableError(self)


class StrikeUnreachableError(UnreachableTargetError):
    """plan_strike's error; `.unreachable` holds the typed result."""

    def __init__(self, unreachable: Unreachable):
        names = unreachable.infeasible_constraints
        super().__init__(unreachable.message + (f"; infeasible constraints: {names}" if names
                                                else ""))
        self.unreachable = unreachable


#: PlannerOptions' fields that declare their bounds, with them (read once: every plan
#: checks them).
_BOUNDED = [(f.name, f.metadata["spec"]) for f in dataclasses.fields(PlannerOptions)
            if "spec" in f.metadata]


def check_bounded_options(options: PlannerOptions) -> None:
    """Raise ConfigError for an option outside the bounds its field declares (the
    fields with a spec; config.check cannot read the others' types)."""
    for name, bound in _BOUNDED:
        value = getattr(options, name)
        if not (math.isfinite(value) and bound.lo <= value <= bound.hi):
            raise ConfigError(f"PlannerOptions.{name} = {value!r} {bound.unit} is out of "
                              f"range: expected a number in [{bound.lo}, {bound.hi}] "
                              f"{bound.unit}")


def validate_request(request: StrikeRequest, robot: RobotParams, options: PlannerOptions) -> np.ndarray:
    """Raise a typed error for a bad technique, side, target or option; return target_A."""
    check_bounded_options(options)
    check_technique(request.technique)
    p = np.asarray(request.target_A, float).ravel()
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InvalidTargetError(f"target_A = {request.target_A!r} must be 3 finite coordinates "
                                 f"[x right, y down, z forward] in metres in the arm frame A")
    if p[2] <= 0.0:
        raise InvalidTargetError(f"target_A = {np.round(p, 3).tolist()} m is behind the robot "
                                 f"(z = {p[2]:.3f} m); targets must be in front, z > 0")
    if np.linalg.norm(p) < options.min_target_distance_m:
        raise InvalidTargetError(f"target_A = {np.round(p, 3).tolist()} m is inside the robot "
                                 f"({np.linalg.norm(p):.3f} m from the shoulder); targets must be "
                                 f"at least {options.min_target_distance_m} m away")
    return p
