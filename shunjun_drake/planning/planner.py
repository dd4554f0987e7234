"""Plan a strike (`plan_strike`) and run plans in a diagram (`StrikePlanner`).

A plan is home -> wind-up -> strike posture, a short dwell on the target,
and the same swing back (time-reversed, so it is as fast and as clear), in
the controller's servo angles. Nothing leaves `plan_strike` that has not been
checked densely against every joint limit and for collisions along the whole
swing (the valid part touching the declared target being the one contact
allowed).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.errors import ConfigError, JointLimitError, UnreachableTargetError
from shunjun_drake.planning.ik import IkFailure, IkOptions, StrikePosture, solve_strike_posture
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.techniques import check_technique
from shunjun_drake.planning.timing import (
    DrakeToppraParametrizer,
    HermiteSpline,
    InfeasibleTimingError,
    PathCollisionError,
    ToppraParametrizer,
    certify,
    check_collisions,
    rest_to_rest_bound,
    swing_path,
)
from shunjun_drake.planning.waypoints import WaypointSet, load_waypoints
from shunjun_drake.robot import NUM_JOINTS, RobotParams
from shunjun_drake.rules import TECHNIQUES

log = logging.getLogger(__name__)


class InvalidTargetError(ConfigError):
    """A strike request's target is NaN, behind the robot or inside it."""


@dataclass
class StrikeRequest:
    """Strike `technique` at target_A (arm frame A, m); a new `request_id` starts a plan."""
    technique: str = "men"
    target_A: list[float] = field(default_factory=lambda: [0.0, -0.08, 0.405])
    # "front" | "right" | "left", or "" for the technique's preferred sides in order.
    side: str = ""
    request_id: int = 0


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
    # Path geometries timed in turn: "through" (shape-preserving cubic through the
    # postures: joints that do not reverse at the wind-up pass it without stopping) and
    # "synchronized" (every joint's rest-to-rest bang-bang profile, synchronised per
    # segment, the last segment straight: toppra on it reaches the bound).
    geometries: tuple = ("through", "synchronized")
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


@dataclass
class StrikePlan:
    """A checked strike: servo angles over time, starting at t = 0 at home."""
    request: StrikeRequest
    side: str
    trajectory: PiecewisePolynomial       # servo angles [rad] (5 x 1) over [0, duration]
    contact_time_s: float                 # first touch of the target in the model [s]
    strike_time_s: float                  # arrival at the strike posture [s]
    duration_s: float
    postures_servo: np.ndarray            # home, wind-up, strike (rows) [rad]
    posture: StrikePosture
    figures: dict = field(default_factory=dict)


@dataclass
class Unreachable:
    """No plan: why, in words and as a reason code (out_of_reach | orientation |
    collision | limits), with the solver's infeasible constraints."""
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


def validate_request(request: StrikeRequest, robot: RobotParams, options: PlannerOptions) -> np.ndarray:
    """Raise a typed error for a bad technique, side or target; return target_A."""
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


def _starts(model: PlanningModel, waypoints: WaypointSet, previous, technique: str, side: str,
            windup_servo):
    """IK starts, best first: the previous strike posture of this technique and side
    (servo angles; a dict keyed (technique, side) or one posture), its stored seed,
    the wind-up, then the waypoint set's generic starts."""
    starts = []
    previous = _previous_posture(previous, technique, side)
    if previous is not None:
        starts.append(("previous", model.to_true(previous)))
    seed = waypoints.seed(technique, side)
    if seed is not None:
        starts.append(("seed", model.to_true(seed)))
    starts.append(("windup", model.to_true(windup_servo)))
    for name in waypoints.ik_starts:
        starts.append((name, model.to_true(waypoints.posture(name))))
    return starts


def try_plan_strike(request: StrikeRequest, *, model: PlanningModel,
                    waypoints: WaypointSet | None = None, previous=None,
                    parametrizer=None, options: PlannerOptions | None = None,
                    check_path: bool = True) -> StrikePlan | Unreachable:
    """Plan a strike, or say why it cannot be done. Bad input raises (see plan_strike)."""
    options = options or PlannerOptions()
    robot = model.robot
    waypoints = waypoints or load_waypoints(robot=robot)
    target_A = validate_request(request, robot, options)
    sides = waypoints.sides(request.technique)
    if request.side:
        if request.side not in sides:
            raise ConfigError(f"technique {request.technique!r} cannot strike from side "
                              f"{request.side!r}; valid sides are {sides}")
        sides = [request.side]
    t0 = time.perf_counter()
    v = robot.velocity_limit
    a = robot.acceleration_limit
    home = waypoints.home_posture
    failures = []
    for side in sides:
      windups = waypoints.windups(request.technique, side)
      for spec in _spec_variants(request.technique, side,
                                 _previous_posture(previous, request.technique, side), model):
        res = solve_strike_posture(model, request.technique, target_A, side=side,
                                   starts=_starts(model, waypoints, previous, request.technique,
                                                 side, windups[0][1]),
                                   options=options.ik, spec=spec)
        if isinstance(res, IkFailure):
            failures.append(res)
            continue
        t_ik = time.perf_counter()
        tw = waypoints.techniques[request.technique]
        derived = (_retract_windups(model, res, tw.retract_m)
                   + _backoff_windups(model, res, tw.backoff_rad))
        if spec.contact == "tip":
            # A thrust starts from its pull-back; without one there is no thrust. The
            # pull-back is reached via the technique's wind-ups (the shinai raised
            # first, so it does not sweep up past the men), or directly.
            windups_here = [
                (f"{wn}+{n}", [wq, w]) for n, w in derived for wn, wq in windups
                if not np.allclose(wq, home)] + [(n, [w]) for n, w in derived]
            if not derived:
                failures.append(IkFailure(request.technique, side, "limits",
                                          f"thrust {np.round(spec.axis_A, 2).tolist()}: the "
                                          f"strike posture cannot be drawn back "
                                          f"{tw.retract_m:g} m along the shinai"))
        else:
            windups_here = [(n, [w]) for n, w in derived + windups]
        for wname, via in windups_here:
            postures = np.array([home, *via, res.q_servo])
            try:
                plan = _time_plan(model, request, side, postures, res, parametrizer, options,
                                  check_path)
            except (InfeasibleTimingError, PathCollisionError, JointLimitError) as e:
                failures.append(IkFailure(request.technique, side,
                                          "collision" if isinstance(e, PathCollisionError)
                                          else "limits", f"via {wname}: {e}"))
                if isinstance(e, InfeasibleTimingError) and spec.contact != "tip":
                    break  # the limits, not the wind-up, are at fault
                continue
            t_end = time.perf_counter()
            plan.figures.update(ik_ms=(t_ik - t0) * 1e3, timing_ms=(t_end - t_ik) * 1e3,
                                plan_ms=(t_end - t0) * 1e3, windup=wname, ik_start=res.start,
                                ik_attempts=len(res.attempts),
                                thrust_axis_A=(list(spec.axis_A) if spec.contact == "tip"
                                               else None))
            return plan
    worst = failures[0]
    names = sorted({n for f in failures for n in f.infeasible_constraints})
    message = "; ".join(f"from {f.side}: {f.message}" for f in failures)
    return Unreachable(request, worst.reason, f"cannot strike {request.technique}: {message}",
                       names, failures)


def _previous_posture(previous, technique: str, side: str):
    """The last strike posture of this technique and side [servo rad], or None."""
    if isinstance(previous, dict):
        return previous.get((technique, side))
    return previous


def _spec_variants(technique: str, side: str, previous=None, model=None):
    """The technique's spec, or for a thrust one spec per thrust direction: in the
    technique's order, or, after a previous thrust, nearest its shinai direction
    first (the neighbouring target is most often struck the same way)."""
    from shunjun_drake.planning.techniques import technique_spec
    spec = technique_spec(technique, side)
    if not spec.thrust_axes_A:
        return [spec]
    axes = list(spec.thrust_axes_A)
    if previous is not None and model is not None:
        from shunjun_drake.kinematics import forward_kinematics
        _, R = forward_kinematics(model.to_true(previous), model.robot.lengths3_m)
        last = R[5][:, 2]
        axes.sort(key=lambda a: -float(np.dot(a, last)))
    return [dataclasses.replace(spec, axis_A=a, axis_cone_deg=spec.thrust_cone_deg)
            for a in axes]


def _geometries(technique: str, options: PlannerOptions) -> tuple[str, ...]:
    """The path geometries to time, in order (tsuki keeps its straight thrust)."""
    return ("synchronized",) if technique == "tsuki" else options.geometries


def _time_plan(model, request, side, postures_servo, posture, parametrizer, options,
               check_path) -> StrikePlan:
    """Time the swing with the parametriser on each candidate geometry in turn; the first
    whose time to contact is within `max_contact_ratio` of the rest-to-rest bang-bang
    bound and whose path is clear is the plan."""
    robot = model.robot
    v, a = robot.velocity_limit, robot.acceleration_limit
    frac = options.limit_fraction
    parametrizer = parametrizer or ToppraParametrizer()
    bound = rest_to_rest_bound(postures_servo, v, a)
    errors = []
    for geometry in _geometries(request.technique, options):
        # The plan is timed in servo angles (the same limits apply to the true angles).
        path = swing_path(postures_servo, v, a, geometry=geometry)
        try:
            approach = parametrizer.parametrize(path, v * frac, a * frac)
        except InfeasibleTimingError as e:
            # toppra can fail numerically on one geometry; Drake's Toppra stands in
            # (the interface exists for that), then the next geometry.
            try:
                approach = DrakeToppraParametrizer(model.plant).parametrize(path, v * frac,
                                                                        a * frac)
            except InfeasibleTimingError as e2:
                errors.append(InfeasibleTimingError(f"{geometry} path: {e}; Drake Toppra: {e2}"))
                continue
        # Dense check of every limit (stretching time, never the path, if needed). The
        # way back is the approach reversed and the dwell a hold, so this covers the plan.
        approach, report = certify(approach, robot.lower, robot.upper, v, a,
                                   dt_s=options.check_dt_s)
        contact = _contact_time(model, approach, posture)
        if request.technique == "tsuki":
            from_tip = _tsuki_first_touch_from_tip(model, approach, posture)
            if from_tip > TSUKI_FIRST_TOUCH_FROM_TIP_M:
                errors.append(InfeasibleTimingError(
                    f"{geometry} path: the shinai would first touch the men "
                    f"{from_tip * 1e3:.0f} mm from its tip (a tsuki lands with the tip)"))
                continue
        t_s, depths, q_s = _penetration_profile(model, approach, posture)
        k = int(np.argmax(depths))
        depth, t_deep = float(depths[k]), float(t_s[k])
        if request.technique == "tsuki" and len(postures_servo) > 2:
            # The thrust starts at the pull-back: until the swing gets there the
            # shinai keeps clear of the men (the servos lag the plan; a swing that
            # grazes the men on the way touches it in the simulation).
            k_pull = int(np.argmin(np.abs(q_s - postures_servo[-2]).max(axis=1)))
            gap = -float(depths[:k_pull + 1].max())
            if gap < TSUKI_CLEAR_BEFORE_THRUST_M:
                errors.append(InfeasibleTimingError(
                    f"{geometry} path: the shinai passes {gap * 1e3:.0f} mm from the men "
                    f"before the thrust (keeps {TSUKI_CLEAR_BEFORE_THRUST_M * 1e3:.0f} mm)"))
                continue
        if depth > options.ik.depth_m + options.max_overshoot_m:
            errors.append(InfeasibleTimingError(
                f"{geometry} path: the shinai would go {depth * 1e3:.1f} mm into the "
                f"{posture_target_name(posture)} at t = {t_deep:.3f} s (aimed "
                f"{options.ik.depth_m * 1e3:.0f} mm, allowed "
                f"{options.max_overshoot_m * 1e3:.0f} mm more)"))
            continue
        if contact > options.max_contact_ratio * bound:
            errors.append(InfeasibleTimingError(
                f"{geometry} path: contact at {contact:.3f} s is {contact / bound:.3f}x the "
                f"rest-to-rest bound {bound:.3f} s"))
            continue
        figures = dict(limits=report.__dict__)
        if check_path:
            true_traj = _offset(approach, robot.offsets)
            try:
                queries, closest, pair = check_collisions(
                    model, true_traj, posture_target(request),
                    clearance_m=options.path_clearance_m)
            except PathCollisionError as e:
                errors.append(e)
                continue
            figures.update(collision_queries=queries, path_clearance_m=closest,
                           path_closest=pair)
        T = approach.end_time()
        final = _strike_and_back(approach, options.dwell_s)
        figures.update(bangbang_s=bound, deepest_penetration_m=depth, contact_vs_bangbang=contact / bound,
                       strike_vs_bangbang=T / bound, contact_error_m=posture.contact_error_m,
                       contact_from_tip_m=posture.contact_from_tip_m,
                       timing=getattr(parametrizer, "name", type(parametrizer).__name__),
                       geometry=geometry)
        # The plan's postures are home, the (last) wind-up and the strike posture; a
        # thrust's full list (home, wind-up, pull-back, strike) is in the figures.
        figures.update(postures_servo=np.asarray(postures_servo).tolist())
        return StrikePlan(request, side, final, contact, T, final.end_time(),
                          np.asarray(postures_servo)[[0, -2, -1]], posture, figures)
    collisions = [e for e in errors if isinstance(e, PathCollisionError)]
    raise (collisions[0] if collisions else errors[0])


def _retract_windups(model: PlanningModel, posture: StrikePosture, retract_m: float) -> list:
    """The strike posture drawn back retract_m along the shinai, its direction kept.

    Newton steps on the square 5x5 system (tip position 3 + shinai direction 2)
    with the package's forward kinematics; [] if it does not converge in the limits.
    """
    from shunjun_drake.kinematics import forward_kinematics
    if retract_m <= 0.0:
        return []
    robot = model.robot
    q = model.to_true(posture.q_servo)
    p, R = forward_kinematics(q, robot.lengths3_m)
    axis = R[5][:, 2]
    goal = p[5] - retract_m * axis
    basis = R[5][:, :2]                        # directions across the shinai

    def residuals(xs):
        pp, RR = forward_kinematics(xs, robot.lengths3_m)     # all configurations at once
        return np.concatenate([pp[:, 5] - goal, RR[:, 5, :, 2] @ basis], axis=1)

    def residual(x):
        return residuals(x[None])[0]

    x = q.copy()
    h = 1e-6
    for _ in range(12):
        rr = residuals(np.vstack([x, x + h * np.eye(5)]))
        r = rr[0]
        if np.abs(r).max() < 1e-6:
            break
        J = (rr[1:] - r).T / h
        try:
            x = x - np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            return []
    w = model.to_servo(x)
    if np.abs(residual(x)).max() > 1e-4 or np.any(w < robot.lower) or np.any(w > robot.upper):
        return []
    return [(f"retract{retract_m:g}", w)]


def _backoff_windups(model: PlanningModel, posture: StrikePosture, backoffs) -> list:
    """Wind-ups that are the strike posture with the wrist pitch backed off [servo rad].

    The sign is the one that moves the tip toward the contact normal (the side the
    blow comes from); back-offs that leave the joint limits are shortened to them.
    """
    from shunjun_drake.kinematics import forward_kinematics
    if not backoffs:
        return []
    robot = model.robot
    q = posture.q_servo
    p, R = forward_kinematics(model.to_true(q), robot.lengths3_m)
    normal = -R[5][:, 1]                        # the swing side (-y of the shinai)
    probe = q.copy()
    probe[4] += 0.05
    p2, _ = forward_kinematics(model.to_true(probe), robot.lengths3_m)
    sign = 1.0 if (p2[5] - p[5]) @ normal > 0 else -1.0
    m = 0.02
    out = []
    for b in backoffs:
        w = q.copy()
        w[4] = float(np.clip(q[4] + sign * b, robot.lower[4] + m, robot.upper[4] - m))
        if abs(w[4] - q[4]) > 0.2:
            out.append((f"backoff{b:g}", w))
    return out


def posture_target(request: StrikeRequest) -> str:
    from shunjun_drake.rules import TECHNIQUE_TARGET
    return TECHNIQUE_TARGET[request.technique]


def _offset(traj, offsets) -> HermiteSpline:
    return HermiteSpline.from_trajectory(traj).offset(offsets)


def _strike_and_back(approach, dwell_s: float) -> PiecewisePolynomial:
    """approach, a hold of dwell_s, then approach backwards in time (one CubicHermite:
    Drake's ReverseTime and ConcatenateInTime on the pieces cost 5x more)."""
    a = HermiteSpline.from_trajectory(approach)
    T = a.end_time()
    t = np.concatenate([a.t, T + dwell_s + (T - a.t[::-1])])
    qq = np.concatenate([a.q, a.q[::-1]], axis=0)
    vv = np.concatenate([a.qd, -a.qd[::-1]], axis=0)
    return PiecewisePolynomial.CubicHermite(t, qq.T, vv.T)


def _contact_time(model, approach, posture: StrikePosture, dt_s: float = 1e-3) -> float:
    """First time the aimed contact's distance reaches the touching distance."""
    from shunjun_drake.kinematics import forward_kinematics
    robot = model.robot
    T = approach.end_time()
    t = np.linspace(max(0.0, T - 0.15), T, 151)
    q = approach.vector_values(t).T
    p, R = forward_kinematics(q, robot.lengths3_m, robot.offsets)
    C = posture.target_A
    if posture.technique == "tsuki":
        gap = np.linalg.norm(p[:, 5] - C, axis=1) - model.shapes["men"].radius_m
    else:
        w, ax = p[:, 4], R[:, 5, :, 2]
        s = np.clip(np.einsum("ij,ij->i", C - w, ax), 0, robot.wrist_to_tip_m)
        foot = w + s[:, None] * ax
        radius = model.shapes[posture_target_name(posture)].radius_m
        gap = np.linalg.norm(C - foot, axis=1) - radius - robot.shinai_radius_m
    hit = np.nonzero(gap <= 0)[0]
    return float(t[hit[0]]) if len(hit) else T


#: A tsuki must land with the tip (hits.TSUKI_TIP_TOLERANCE_M = 2 cm); the model's
#: first touch must be within this of the tip, leaving room for the servos' lag.
TSUKI_FIRST_TOUCH_FROM_TIP_M = 0.012


#: Until a tsuki's swing reaches the pull-back, the shinai keeps this far from the men.
TSUKI_CLEAR_BEFORE_THRUST_M = 0.015


def _tsuki_first_touch_from_tip(model, approach, posture: StrikePosture) -> float:
    """Where along the shinai (from the tip) the valid part first touches the men [m].

    The tip is aimed at the men, but a swing that comes in from the side can
    touch it first with the side of the shinai: a wrong-part tsuki.
    """
    from shunjun_drake.kinematics import forward_kinematics
    robot = model.robot
    T = approach.end_time()
    t = np.linspace(max(0.0, T - 0.2), T, 201)
    q = approach.vector_values(t).T
    p, R = forward_kinematics(q, robot.lengths3_m, robot.offsets)
    u = np.linspace(0.0, robot.valid_part_m, 41)                    # back from the tip
    pts = p[:, 5][:, None, :] - u[None, :, None] * R[:, 5, :, 2][:, None, :]
    gap = (np.linalg.norm(pts - posture.target_A, axis=2) - model.shapes["men"].radius_m
           - robot.shinai_radius_m)
    touching = np.nonzero((gap <= 0).any(axis=1))[0]
    if not len(touching):
        return 0.0
    k = touching[0]
    return float(u[np.argmin(gap[k])])


def deepest_penetration(model, approach, posture: StrikePosture, dt_s: float = 1e-3):
    """(depth [m], time [s]) of the deepest the valid part goes into the target along
    the approach, the valid part being the flat-ended cylinder it is in the scene and
    the target a sphere of its radius round its centre (for the do, a lower bound of
    the cylinder's depth)."""
    t, depth, _ = _penetration_profile(model, approach, posture, dt_s)
    k = int(np.argmax(depth))
    return float(depth[k]), float(t[k])


def _penetration_profile(model, approach, posture: StrikePosture, dt_s: float = 1e-3):
    """Sample times, the valid part's depth into the target (negative: the gap) and
    the joint angles along the approach (see deepest_penetration)."""
    from shunjun_drake.kinematics import forward_kinematics
    robot = model.robot
    T = approach.end_time()
    t = np.arange(0.0, T, dt_s)
    t = np.append(t, T)
    q = approach.vector_values(t).T
    p, R = forward_kinematics(q, robot.lengths3_m, robot.offsets)
    tip, ax = p[:, 5], R[:, 5, :, 2]
    r = posture.target_A - tip
    s = np.einsum("ij,ij->i", r, ax)                       # beyond the tip along the axis
    rho = np.linalg.norm(r - s[:, None] * ax, axis=1)      # off the axis
    v, rs = robot.valid_part_m, robot.shinai_radius_m
    s_out = np.where(s > 0, s, np.where(s < -v, -v - s, 0.0))
    rho_out = np.maximum(rho - rs, 0.0)
    dist = np.hypot(s_out, rho_out)
    inside = (s_out == 0) & (rho_out == 0)
    dist = np.where(inside, -np.minimum(rs - rho, np.minimum(-s, v + s)), dist)
    depth = model.shapes[posture_target_name(posture)].radius_m - dist
    return t, depth, q


def posture_target_name(posture: StrikePosture) -> str:
    from shunjun_drake.rules import TECHNIQUE_TARGET
    return TECHNIQUE_TARGET[posture.technique]


def plan_strike(request: StrikeRequest, *, model: PlanningModel, previous=None,
                waypoints: WaypointSet | None = None, parametrizer=None,
                options: PlannerOptions | None = None) -> StrikePlan:
    """Plan a strike; raise StrikeUnreachableError (with `.unreachable`) when it cannot be done.

    Bad input raises ConfigError (unknown technique or side) or InvalidTargetError
    (NaN target, behind or inside the robot).
    """
    out = try_plan_strike(request, model=model, previous=previous, waypoints=waypoints,
                          parametrizer=parametrizer, options=options)
    if isinstance(out, Unreachable):
        raise out.error()
    return out


def warm_up(model: PlanningModel, waypoints: WaypointSet | None = None,
            options: PlannerOptions | None = None) -> float:
    """Plan one men strike and throw it away; returns how long it took [s].

    The first plan in a process imports toppra (and SciPy under it) and loads the
    compiled kernels, ~0.7 s; a robot does that before the match, not on its first
    strike. The target is the model's opponent's men, or the default request's.
    """
    t0 = time.perf_counter()
    target = (model.target_centre_O_to_A("men") if model.opponent is not None
              else StrikeRequest().target_A)
    try_plan_strike(StrikeRequest("men", list(target), "", 0), model=model,
                    waypoints=waypoints, options=options)
    return time.perf_counter() - t0


# --------------------------------------------------------------------------
@dataclass
class PlannerStatus:
    """What the planner last did (the `plan_figures` output)."""
    request_id: int = -1
    ok: bool = False
    message: str = "idle"
    plan: StrikePlan | None = None
    unreachable: Unreachable | None = None
    start_time_s: float = math.nan
    # (technique, side) -> the last strike posture planned for it [servo rad]: the IK's
    # first start next time.
    previous: dict = field(default_factory=dict)

    def __deepcopy__(self, memo):
        """A copy that shares the plan: plans are never changed once made, and Drake copies
        the planner's state at every update (a deep copy of a plan's trajectory each
        10 ms cost a tenth of the simulation's time)."""
        return dataclasses.replace(self, previous=dict(self.previous))


class StrikePlanner(LeafSystem):
    """Turns strike requests into desired servo angles over time.

    .. pydrake_system::

        name: StrikePlanner
        input_ports:
        - request
        output_ports:
        - position
        - busy
        - contact_time
        - plan_figures

    ``request``: a StrikeRequest (abstract; unconnected, ``request_id`` <= 0 (the
    StrikeSelector's "nothing yet") or a repeated ``request_id`` does nothing). A
    new id while idle is planned at the next update; while busy it is ignored (and
    reported in ``plan_figures``).
    ``position``: desired servo angles [rad] (5); home when idle.
    ``busy``: 1 while a plan runs. ``contact_time``: the running (or last)
    plan's contact time in diagram time [s], NaN if none. ``plan_figures``:
    a PlannerStatus. Outputs depend on state and time only, so
    ``station.position <- planner.position`` makes no algebraic loop.
    """

    def __init__(self, model: PlanningModel, *, waypoints: WaypointSet | None = None,
                 options: PlannerOptions | None = None, period_s: float = 0.01,
                 parametrizer=None, warm: bool = True):
        super().__init__()
        self._model = model
        self._waypoints = waypoints or load_waypoints(robot=model.robot)
        if warm:   # the first plan's one-time imports now, not on the first strike
            warm_up(model, self._waypoints, options)
        self._options = options or PlannerOptions()
        self._parametrizer = parametrizer
        self._home = self._waypoints.home_posture
        self._request = self.DeclareAbstractInputPort("request", AbstractValue.Make(StrikeRequest()))
        self._status = self.DeclareAbstractState(AbstractValue.Make(PlannerStatus()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        deps = {self.all_state_ticket(), self.time_ticket()}
        self.DeclareVectorOutputPort("position", NUM_JOINTS, self._calc_position,
                                     prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("busy", 1, self._calc_busy, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("contact_time", 1, self._calc_contact,
                                     prerequisites_of_calc=deps)
        self.DeclareAbstractOutputPort("plan_figures", lambda: AbstractValue.Make(PlannerStatus()),
                                       self._calc_figures,
                                       prerequisites_of_calc={self.all_state_ticket()})

    def _running(self, status: PlannerStatus, t: float) -> bool:
        return status.plan is not None and t < status.start_time_s + status.plan.duration_s

    def _update(self, context, state):
        if not self._request.HasValue(context):
            return EventStatus.DidNothing()
        request = self._request.Eval(context)
        status = context.get_abstract_state(int(self._status)).get_value()
        if request.request_id <= 0 or request.request_id == status.request_id:
            return EventStatus.DidNothing()      # no request yet, or this one is done
        t = context.get_time()
        if self._running(status, t):
            return EventStatus.DidNothing()
        previous = dict(status.previous)
        try:
            out = try_plan_strike(request, model=self._model, waypoints=self._waypoints,
                                  previous=previous, parametrizer=self._parametrizer,
                                  options=self._options)
        except (ConfigError, UnreachableTargetError) as e:
            new = PlannerStatus(request.request_id, False, str(e), None, None, math.nan)
        else:
            if isinstance(out, Unreachable):
                log.warning("strike %d unreachable: %s", request.request_id, out.message)
                new = PlannerStatus(request.request_id, False, out.message, None, out, math.nan,
                                    previous)
            else:
                previous[(request.technique, out.side)] = out.postures_servo[-1]
                new = PlannerStatus(request.request_id, True, "planned", out, None, t, previous)
        state.get_mutable_abstract_state(int(self._status)).set_value(new)
        return EventStatus.Succeeded()

    def _calc_position(self, context, output: BasicVector):
        status = context.get_abstract_state(int(self._status)).get_value()
        t = context.get_time()
        q = self._home
        if status.plan is not None and status.ok:
            tau = min(max(t - status.start_time_s, 0.0), status.plan.duration_s)
            q = status.plan.trajectory.value(tau).ravel()
        output.SetFromVector(q)

    def _calc_busy(self, context, output: BasicVector):
        status = context.get_abstract_state(int(self._status)).get_value()
        output.SetFromVector([1.0 if self._running(status, context.get_time()) else 0.0])

    def _calc_contact(self, context, output: BasicVector):
        status = context.get_abstract_state(int(self._status)).get_value()
        value = (status.start_time_s + status.plan.contact_time_s) if status.plan else math.nan
        output.SetFromVector([value])

    def _calc_figures(self, context, output):
        output.set_value(context.get_abstract_state(int(self._status)).get_value())


__all__ = ["StrikeRequest", "StrikePlan", "Unreachable", "StrikePlanner", "PlannerOptions",
           "PlannerStatus", "plan_strike", "try_plan_strike", "warm_up", "StrikeUnreachableError",
           "InvalidTargetError", "TECHNIQUES"]
