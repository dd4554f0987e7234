"""Plan a strike: `try_plan_strike` (a StrikePlan or an Unreachable), `plan_strike` (the
same, raising), and `warm_up`.

A plan is home -> wind-up -> strike posture (blended through the wind-up:
path.overlapped_swing), met at the set contact speed and followed through beyond it
(through.py; or, at contact speed 0, reached at rest; a thrust's contact speed capped so
that its predicted peak force stays in bounds, impact.py), a short dwell there, and the
same swing back (time-reversed, so it is as fast and as clear), in the controller's
servo angles. Nothing leaves `plan_strike` that has not been
checked densely against every joint limit and for collisions along the whole
swing (the valid part touching the declared target being the one contact
allowed), and, where the model keeps the sticks an unseen shinai may be, refused when
it meets more than a share of them (hidden_risk.py). The StrikePlanner system
(system.py) runs plans in a diagram.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from shunjun_drake.errors import ConfigError, JointLimitError
from shunjun_drake.geometry import ObstacleSet
from shunjun_drake.kinematics import forward_kinematics, tip_jacobian
from shunjun_drake.planning.certify import (
    certify,
    contact_time,
    penetration_profile,
    posture_target_name,
    tsuki_first_touch_from_tip,
)
from shunjun_drake.planning.collision import PathCollisionError, check_collisions, check_posture
from shunjun_drake.planning.hidden_risk import hidden_risk
from shunjun_drake.planning.ik import PREVIOUS_START, IkFailure, solve_strike_posture
from shunjun_drake.planning.impact import effective_mass_kg, impact_force_n, impact_speed_cap
from shunjun_drake.planning.model import (
    FOLLOW_THROUGH_MEETS,
    PlanningModel,
    follow_through_context,
)
from shunjun_drake.planning.opponent_path import OpponentPath
from shunjun_drake.planning.path import rest_to_rest_bound, swing_path
from shunjun_drake.planning.seen import check_seen_obstacles, unexplained_boxes
from shunjun_drake.planning.spline import HermiteSpline
from shunjun_drake.planning.strike import (
    PlannerOptions,
    StrikePlan,
    StrikeRequest,
    Unreachable,
    validate_request,
)
from shunjun_drake.planning.techniques import technique_spec, thrust_axes
from shunjun_drake.planning.through import (
    CRUISE_S,
    cruise_cap,
    first_touch,
    follow_through,
    strike_direction,
    through_path,
    tip_velocity,
)
from shunjun_drake.planning.timing import (
    DrakeToppraParametrizer,
    InfeasibleTimingError,
    ToppraParametrizer,
)
from shunjun_drake.planning.waypoints import WaypointSet, load_waypoints
from shunjun_drake.planning.windups import backoff_windups, retract_windups
from shunjun_drake.rules import TECHNIQUE_TARGET

#: A tsuki must land with the tip (hits.TSUKI_TIP_TOLERANCE_M = 2 cm); the model's
#: first touch must be within this of the tip, leaving room for the servos' lag [m].
TSUKI_FIRST_TOUCH_FROM_TIP_M = 0.012
#: Until a tsuki's swing reaches the pull-back, the shinai keeps this far from the men [m].
TSUKI_CLEAR_BEFORE_THRUST_M = 0.015
#: A follow-through that would bring the arm into something (the shinai into what
#: PlannerOptions.follow_through_meets does not let it meet) is tried again at these
#: fractions of its length (0: none, the rest-to-rest touch).
FOLLOW_THROUGH_SCALES = (1.0, 0.5, 0.25, 0.0)


def _starts(model: PlanningModel, waypoints: WaypointSet, previous, technique: str, side: str,
            windup_servo):
    """IK starts, best first: the previous strike posture of this technique and side
    (servo angles; a dict keyed (technique, side) or one posture), its stored seed,
    the wind-up, then the waypoint set's generic starts."""
    starts = []
    previous = _previous_posture(previous, technique, side)
    if previous is not None:
        starts.append((PREVIOUS_START, model.to_true(previous)))
    seed = waypoints.seed(technique, side)
    if seed is not None:
        starts.append(("seed", model.to_true(seed)))
    starts.append(("windup", model.to_true(windup_servo)))
    for name in waypoints.ik_starts:
        starts.append((name, model.to_true(waypoints.posture(name))))
    return starts


def surveyed_aim(model: PlanningModel, request: StrikeRequest, within_m: float
                 ) -> StrikeRequest:
    """`request` aimed at the model's own centre of its target when the model's opponent
    was surveyed (it has an opponent spec of its own) and the request's target lies
    within `within_m` of that centre (PlannerOptions.survey_aim_m); else `request`."""
    target = TECHNIQUE_TARGET.get(request.technique)
    if within_m <= 0 or model.opponent_spec is None or target not in model.shapes:
        return request
    centre = model.target_centre_O_to_A(target)
    if not np.linalg.norm(np.asarray(request.target_A, float) - centre) <= within_m:
        return request
    return dataclasses.replace(request, target_A=[float(v) for v in centre])


def try_plan_strike(request: StrikeRequest, *, model: PlanningModel,
                    waypoints: WaypointSet | None = None, previous=None,
                    parametrizer=None, options: PlannerOptions | None = None,
                    check_path: bool = True,
                    obstacles: ObstacleSet | None = None,
                    opponent_path: OpponentPath | None = None) -> StrikePlan | Unreachable:
    """Plan a strike, or say why it cannot be done. Bad input raises (see plan_strike).

    ``obstacles``: what the camera saw of the opponent besides its targets, in A
    (CameraToArm's ``obstacles_A``); when given and measured, the swing keeps clear
    of those boxes too, the ones the fitted model does not explain or, with
    ``options.seen_obstacles = "replace"``, all of them instead of the model's
    opponent parts (seen.py). Without a set the model's opponent stands alone.
    ``opponent_path``: where a moving opponent (the model's, and the boxes) is at each
    time of the plan (opponent_path.py); the swing and its way home are checked
    against it there. None: it stands where the model has it.
    """
    options = options or PlannerOptions()
    if obstacles is not None and not obstacles.measured:
        obstacles = None
    if options.follow_through_meets not in FOLLOW_THROUGH_MEETS:
        raise ConfigError(f"PlannerOptions.follow_through_meets is "
                          f"{options.follow_through_meets!r}; use one of {FOLLOW_THROUGH_MEETS}")
    if options.seen_obstacles not in ("add", "replace"):
        raise ConfigError(f"PlannerOptions.seen_obstacles is {options.seen_obstacles!r}; "
                          f"use 'add' or 'replace'")
    if obstacles is not None and options.seen_obstacles == "add":
        obstacles = dataclasses.replace(obstacles, boxes=unexplained_boxes(model, obstacles))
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
    home = waypoints.home_posture
    failures = []
    for side in sides:
        windups = waypoints.windups(request.technique, side)
        for spec in _spec_variants(request.technique, side,
                                   _previous_posture(previous, request.technique, side), model,
                                   target_A):
            res = solve_strike_posture(model, request.technique, target_A, side=side,
                                       starts=_starts(model, waypoints, previous, request.technique,
                                                     side, windups[0][1]),
                                       options=options.ik, spec=spec)
            if isinstance(res, IkFailure):
                failures.append(res)
                continue
            t_ik = time.perf_counter()
            tw = waypoints.techniques[request.technique]
            derived = (retract_windups(model, res, tw.retract_m)
                       + backoff_windups(model, res, tw.backoff_rad))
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
                                      check_path, obstacles, opponent_path)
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


def _spec_variants(technique: str, side: str, previous=None, model=None, target_A=None):
    """The technique's spec, or for a thrust one spec per thrust direction
    (techniques.thrust_axes: the fixed ones that reach target_A, then ones aimed at
    it): in that order, or, after a previous thrust, nearest its shinai direction
    first (the neighbouring target is most often struck the same way)."""
    spec = technique_spec(technique, side)
    if not spec.thrust_axes_A:
        return [spec]
    axes = (thrust_axes(spec, target_A) if target_A is not None
            else list(spec.thrust_axes_A))
    if previous is not None and model is not None:
        _, R = forward_kinematics(model.to_true(previous), model.robot.lengths3_m)
        last = R[5][:, 2]
        axes.sort(key=lambda a: -float(np.dot(a, last)))
    return [dataclasses.replace(spec, axis_A=a, axis_cone_deg=spec.thrust_cone_deg)
            for a in axes]


def _geometries(technique: str, options: PlannerOptions) -> tuple[str, ...]:
    """The path geometries to time, in order (tsuki keeps its straight thrust: not the
    cubic through the postures)."""
    return (tuple(g for g in options.geometries if g != "through") if technique == "tsuki"
            else options.geometries)


class FollowThroughCollisionError(PathCollisionError):
    """The follow-through past the strike posture would bring the arm into something."""


def _time_plan(model, request, side, postures_servo, posture, parametrizer, options,
               check_path, obstacles=None, opponent_path=None) -> StrikePlan:
    """Time the swing with the parametriser on each candidate geometry in turn; the first
    whose time to contact is within `max_contact_ratio` of the rest-to-rest bang-bang
    bound and whose path is clear is the plan. A follow-through that is not clear is
    shortened (FOLLOW_THROUGH_SCALES), down to none: the rest-to-rest touch."""
    parametrizer = parametrizer or ToppraParametrizer()
    options, impact = _impact_capped(model, posture, options)
    bound = rest_to_rest_bound(postures_servo, model.robot.velocity_limit,
                               model.robot.acceleration_limit)
    scales = FOLLOW_THROUGH_SCALES if options.contact_speed_m_s > 0 else (0.0,)
    errors = []
    for geometry in _geometries(request.technique, options):
        for scale in scales:
            try:
                plan = _candidate(model, request, side, postures_servo, posture, geometry,
                                  scale, parametrizer, options, check_path, bound, obstacles,
                                  opponent_path)
            except FollowThroughCollisionError as e:
                errors.append(e)
                continue
            except (InfeasibleTimingError, PathCollisionError) as e:
                errors.append(e)
                break
            if impact is not None:
                impact.update(predicted_contact_force_n=impact_force_n(
                    impact["effective_mass_kg"], plan.figures["contact_speed_m_s"], options))
            plan.figures.update(impact or {})
            return plan
    collisions = [e for e in errors if isinstance(e, PathCollisionError)]
    raise (collisions[0] if collisions else errors[0])


def _impact_capped(model, posture, options: PlannerOptions):
    """(options with a thrust's contact speed capped so that its predicted peak force is
    within the bound, the figures of the impact: effective mass, speed cap); a swing's
    options unchanged, and None."""
    if posture.technique != "tsuki":
        return options, None
    mass = effective_mass_kg(model, posture.q_true, posture.contact_from_tip_m,
                             strike_direction(model, posture))
    cap = impact_speed_cap(mass, options)
    if cap < options.contact_speed_m_s:
        options = dataclasses.replace(options, contact_speed_m_s=cap)
    return options, dict(effective_mass_kg=mass, contact_speed_cap_m_s=cap)


def _candidate(model, request, side, postures_servo, posture, geometry, scale, parametrizer,
               options, check_path, bound, obstacles=None, opponent_path=None) -> StrikePlan:
    """The plan on one path geometry with the follow-through at `scale` of its length
    (0: none), or the InfeasibleTimingError or PathCollisionError that refuses it.
    With an `opponent_path` every part is checked against the opponent where it is
    then, and the way home too (it retraces the approach while the opponent moves on)."""
    robot = model.robot
    approach, k_strike, through = _timed_swing(model, postures_servo, posture, geometry,
                                               parametrizer, options, scale, check_path)
    approach, report = approach
    # The swing up to the strike posture; past it (the follow-through) the target
    # stops the shinai, so only its depth is bounded (`max_penetration_m`).
    to_strike = HermiteSpline(approach.t[:k_strike + 1], approach.q[:k_strike + 1],
                              approach.qd[:k_strike + 1])
    contact = contact_time(model, to_strike, posture)
    if request.technique == "tsuki":
        from_tip = tsuki_first_touch_from_tip(model, to_strike, posture)
        if from_tip > TSUKI_FIRST_TOUCH_FROM_TIP_M:
            raise InfeasibleTimingError(
                f"{geometry} path: the shinai would first touch the men "
                f"{from_tip * 1e3:.0f} mm from its tip (a tsuki lands with the tip)")
    t_s, depths, q_s = penetration_profile(model, to_strike, posture)
    k = int(np.argmax(depths))
    depth, t_deep = float(depths[k]), float(t_s[k])
    if request.technique == "tsuki" and len(postures_servo) > 2:
        # The thrust starts at the pull-back: until the swing gets there the
        # shinai keeps clear of the men (the servos lag the plan; a swing that
        # grazes the men on the way touches it in the simulation).
        k_pull = int(np.argmin(np.abs(q_s - postures_servo[-2]).max(axis=1)))
        gap = -float(depths[:k_pull + 1].max())
        if gap < TSUKI_CLEAR_BEFORE_THRUST_M:
            raise InfeasibleTimingError(
                f"{geometry} path: the shinai passes {gap * 1e3:.0f} mm from the men "
                f"before the thrust (keeps {TSUKI_CLEAR_BEFORE_THRUST_M * 1e3:.0f} mm)")
    if depth > options.ik.depth_m + options.max_overshoot_m:
        raise InfeasibleTimingError(
            f"{geometry} path: the shinai would go {depth * 1e3:.1f} mm into the "
            f"{posture_target_name(posture)} at t = {t_deep:.3f} s (aimed "
            f"{options.ik.depth_m * 1e3:.0f} mm, allowed "
            f"{options.max_overshoot_m * 1e3:.0f} mm more)")
    # A swing through the target cruises into it at the contact speed (through.CRUISE_S).
    allowed = options.max_contact_ratio * bound + (CRUISE_S if k_strike < len(approach.t) - 1
                                                   else 0.0)
    if contact > allowed:
        raise InfeasibleTimingError(
            f"{geometry} path: contact at {contact:.3f} s is {contact / bound:.3f}x the "
            f"rest-to-rest bound {bound:.3f} s")
    figures = dict(limits=report.__dict__)
    if check_path:
        if k_strike < len(approach.t) - 1:
            # The follow-through (first: it is short, and a shorter one is tried when
            # it is not clear): the shinai may meet the opponent, or only the target
            # (options.follow_through_meets; the target stops it), the rest of the arm
            # keeps clear of everything.
            past = HermiteSpline(approach.t[k_strike:], approach.q[k_strike:],
                                 approach.qd[k_strike:])
            try:
                _, closest, pair = check_collisions(
                    model, _offset(past, robot.offsets),
                    follow_through_context(TECHNIQUE_TARGET[request.technique],
                                           options.follow_through_meets),
                    clearance_m=options.path_clearance_m, opponent_path=opponent_path)
            except PathCollisionError as e:
                raise FollowThroughCollisionError(
                    f"{geometry} path, the follow-through at {scale:g} of its length: {e}"
                ) from e
            figures.update(follow_through_clearance_m=closest, follow_through_closest=pair)
        true_traj = _offset(to_strike, robot.offsets)
        target = TECHNIQUE_TARGET[request.technique]
        replace = obstacles is not None and options.seen_obstacles == "replace"
        queries, closest, pair = check_collisions(
            model, true_traj, model.seen_key(target) if replace else target,
            clearance_m=options.path_clearance_m, opponent_path=opponent_path)
        seen = (None if obstacles is None else check_seen_obstacles(
            model, true_traj, obstacles, clearance_m=options.path_clearance_m,
            opponent_path=opponent_path))
        if opponent_path is not None:
            figures.update(way_home_clearance_m=_check_way_home(
                model, approach, k_strike, request, options, obstacles, opponent_path))
        if model.hidden_sticks is not None:
            # There and back (the way home retraces it: the same arm poses, the
            # opponent where its path has it then).
            whole = _offset(approach, robot.offsets)
            risk = hidden_risk(model, whole, clearance_m=options.path_clearance_m,
                               opponent_path=opponent_path)
            if opponent_path is not None:
                risk = max(risk, hidden_risk(
                    model, whole, clearance_m=options.path_clearance_m,
                    opponent_path=opponent_path.mirrored(
                        about_s=float(approach.t[-1]) + options.dwell_s / 2)))
            if risk > options.max_hidden_risk:
                raise PathCollisionError(
                    f"{geometry} path: the swing meets {risk:.0%} of the sticks the "
                    f"opponent's unseen shinai may be (allowed "
                    f"{options.max_hidden_risk:.0%}); refused")
            figures.update(hidden_risk=risk)
        figures.update(collision_queries=queries, path_clearance_m=closest,
                       path_closest=pair,
                       obstacles="model" if obstacles is None else options.seen_obstacles,
                       seen_obstacles=None if obstacles is None else len(obstacles.boxes),
                       seen_clearance_m=seen)
    T = to_strike.end_time()
    final = _strike_and_back(approach, options.dwell_s)
    figures.update(bangbang_s=bound, deepest_penetration_m=depth, contact_vs_bangbang=contact / bound,
                   strike_vs_bangbang=T / bound, contact_error_m=posture.contact_error_m,
                   contact_from_tip_m=posture.contact_from_tip_m,
                   timing=getattr(parametrizer, "name", type(parametrizer).__name__),
                   geometry=geometry, **_contact_figures(model, approach, posture, contact),
                   **through)
    # The plan's postures are home, the (last) wind-up and the strike posture; a
    # thrust's full list (home, wind-up, pull-back, strike) is in the figures.
    figures.update(postures_servo=np.asarray(postures_servo).tolist())
    return StrikePlan(request, side, final, contact, T, final.end_time(),
                      np.asarray(postures_servo)[[0, -2, -1]], posture, figures)


def _timed_swing(model, postures_servo, posture, geometry, parametrizer, options,
                 scale: float = 1.0, check_path: bool = False):
    """((the certified approach, its LimitReport), the index of the strike posture among
    its knots, figures of the follow-through) on one path geometry.

    With a contact speed (and a parametriser that can pass a point at speed) the path
    goes on through the strike posture to the follow-through (through.py), at `scale`
    of its length; else, or when there is no room for one (or scale is 0), it stops
    at the strike posture. With `check_path`, a follow-through whose end (where the
    swing rests) the path check would refuse is refused before it is timed."""
    robot = model.robot
    v, a = robot.velocity_limit, robot.acceleration_limit
    frac = options.limit_fraction
    q_follow = None
    if (options.contact_speed_m_s > 0 and scale > 0
            and hasattr(parametrizer, "parametrize_through")):
        q_follow = follow_through(model, posture, postures_servo[-2], options.contact_speed_m_s,
                                  v * frac, a * frac, options.max_penetration_m, scale=scale,
                                  of_radius=options.max_penetration_of_radius)
    if q_follow is not None:
        q_follow, ft_depth = q_follow
        if check_path:
            try:
                check_posture(model, model.to_true(q_follow),
                              follow_through_context(TECHNIQUE_TARGET[posture.technique],
                                                     options.follow_through_meets),
                              clearance_m=options.path_clearance_m)
            except PathCollisionError as e:
                raise FollowThroughCollisionError(
                    f"{geometry} path, the follow-through at {scale:g} of its length: {e}"
                ) from e
        path, s_strike, s_last = through_path(postures_servo, q_follow, v, a, geometry=geometry,
                                              thrust=posture.technique == "tsuki")
        # The contact speed is set where the path first touches the target.
        s_touch = first_touch(model, path, s_strike, s_last, posture)
        q_touch = path.value(s_touch).ravel()
        dq = path.derivative(1).value(s_touch).ravel()
        gain = float(np.linalg.norm(tip_jacobian(q_touch, robot.lengths3_m, robot.offsets) @ dq))
        sd_touch = options.contact_speed_m_s / max(gain, 1e-12)
        try:
            approach, _, k_touch = parametrizer.parametrize_through(
                path, v * frac, a * frac, s_touch, sd_touch,
                speed_cap=cruise_cap(model, path, s_touch, sd_touch, options.contact_speed_m_s))
        except InfeasibleTimingError as e:
            raise InfeasibleTimingError(f"{geometry} path: {e}") from e
        certified = certify(approach, robot.lower, robot.upper, v, a, dt_s=options.check_dt_s)
        # The strike posture's knot: the first at or past it along the follow-through.
        d = (certified[0].q[k_touch:] - posture.q_servo) @ (q_follow - posture.q_servo)
        k_strike = k_touch + int(np.argmax(d >= 0))
        return certified, k_strike, dict(follow_through_depth_m=ft_depth,
                                         follow_through_servo=q_follow.tolist())
    # The plan is timed in servo angles (the same limits apply to the true angles).
    path = swing_path(postures_servo, v, a, geometry=geometry)
    try:
        approach = parametrizer.parametrize(path, v * frac, a * frac)
    except InfeasibleTimingError as e:
        # toppra can fail numerically on one geometry; Drake's Toppra stands in
        # (the interface exists for that), then the next geometry.
        try:
            approach = DrakeToppraParametrizer(model.plant).parametrize(path, v * frac, a * frac)
        except InfeasibleTimingError as e2:
            raise InfeasibleTimingError(f"{geometry} path: {e}; Drake Toppra: {e2}") from e2
    # Dense check of every limit (stretching time, never the path, if needed). The
    # way back is the approach reversed and the dwell a hold, so this covers the plan.
    certified = certify(approach, robot.lower, robot.upper, v, a, dt_s=options.check_dt_s)
    return certified, len(certified[0].t) - 1, dict(follow_through_depth_m=0.0)


def _contact_figures(model, approach, posture, contact_s: float) -> dict:
    """The planned tip speed at the first touch [m/s] and its angle from the technique's
    direction [deg] (through.strike_direction)."""
    vel = tip_velocity(model, approach, contact_s)[0]
    speed = float(np.linalg.norm(vel))
    n = strike_direction(model, posture)
    angle = (float(np.degrees(np.arccos(np.clip(vel @ n / speed, -1.0, 1.0))))
             if speed > 0 else 0.0)
    return dict(contact_speed_m_s=speed, contact_direction_deg=angle)


def _offset(traj, offsets) -> HermiteSpline:
    return HermiteSpline.from_trajectory(traj).offset(offsets)


def _check_way_home(model, approach, k_strike, request, options, obstacles,
                    opponent_path: OpponentPath) -> float:
    """The closest the way home (`_strike_and_back`: the approach backwards in time after
    the dwell) comes to what it may not touch, against the opponent where opponent_path
    has it then [m]: the approach's parts checked as the forward checks do (the
    follow-through, then the swing to the strike posture and its seen boxes), with the
    path mirrored onto the way home's times. Raises PathCollisionError, named so."""
    robot, target = model.robot, TECHNIQUE_TARGET[request.technique]
    back = opponent_path.mirrored(about_s=float(approach.t[-1]) + options.dwell_s / 2)
    to_strike = _offset(HermiteSpline(approach.t[:k_strike + 1], approach.q[:k_strike + 1],
                                      approach.qd[:k_strike + 1]), robot.offsets)
    replace = obstacles is not None and options.seen_obstacles == "replace"
    parts = [(to_strike, model.seen_key(target) if replace else target)]
    if k_strike < len(approach.t) - 1:
        parts.append((_offset(HermiteSpline(approach.t[k_strike:], approach.q[k_strike:],
                                            approach.qd[k_strike:]), robot.offsets),
                      follow_through_context(target, options.follow_through_meets)))
    closest = np.inf
    try:
        for traj, context in parts[::-1]:
            closest = min(closest, check_collisions(
                model, traj, context, clearance_m=options.path_clearance_m,
                opponent_path=back)[1])
        if obstacles is not None:
            closest = min(closest, check_seen_obstacles(
                model, to_strike, obstacles, clearance_m=options.path_clearance_m,
                opponent_path=back))
    except PathCollisionError as e:
        raise PathCollisionError(f"on the way home (the moving opponent): {e}") from e
    return float(closest)


def _strike_and_back(approach, dwell_s: float) -> HermiteSpline:
    """approach, a hold of dwell_s, then approach backwards in time (one cubic Hermite:
    Drake's ReverseTime and ConcatenateInTime on the pieces cost 5x more; the plan
    builds its PiecewisePolynomial when one is read, StrikePlan.trajectory)."""
    a = HermiteSpline.from_trajectory(approach)
    T = a.end_time()
    t = np.concatenate([a.t, T + dwell_s + (T - a.t[::-1])])
    qq = np.concatenate([a.q, a.q[::-1]], axis=0)
    vv = np.concatenate([a.qd, -a.qd[::-1]], axis=0)
    return HermiteSpline(t, qq, vv)


def plan_strike(request: StrikeRequest, *, model: PlanningModel, previous=None,
                waypoints: WaypointSet | None = None, parametrizer=None,
                options: PlannerOptions | None = None,
                obstacles: ObstacleSet | None = None) -> StrikePlan:
    """Plan a strike; raise StrikeUnreachableError (with `.unreachable`) when it cannot be done.

    Bad input raises ConfigError (unknown technique or side) or InvalidTargetError
    (NaN target, behind or inside the robot).
    """
    out = try_plan_strike(request, model=model, previous=previous, waypoints=waypoints,
                          parametrizer=parametrizer, options=options, obstacles=obstacles)
    if isinstance(out, Unreachable):
        raise out.error()
    return out


def warm_up(model: PlanningModel, waypoints: WaypointSet | None = None,
            options: PlannerOptions | None = None) -> float:
    """Plan one men strike and throw it away; returns how long it took [s].

    The first plan in a process loads the compiled kernels and fills the planner's
    caches (toppra's constraints, the parsed waypoints), some tens of ms; a robot does
    that before the match, not on its first strike. The target is the model's
    opponent's men, or the default request's.
    """
    t0 = time.perf_counter()
    target = (model.target_centre_O_to_A("men") if model.opponent is not None
              else StrikeRequest().target_A)
    try_plan_strike(StrikeRequest("men", list(target), "", 0), model=model,
                    waypoints=waypoints, options=options)
    return time.perf_counter() - t0
