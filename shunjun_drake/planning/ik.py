"""The strike posture by constrained inverse kinematics on the planning plant.

`solve_strike_posture` solves the IK problem (ik_problem.py) from each start in
turn, with the clearance as an active set: the problem is solved without it, and
if that posture is clear it is the answer; else one `AddDistanceConstraint` per
pair found near it (a cheap query each per iteration; the first round takes every
pair within a wider margin, as SNOPT moves the arm farther than the later rounds'),
adding pairs the re-check finds too close. Should that fail, `AddMinimumDistanceLowerBoundConstraint` over
every pair at once, then the same from each start's no-clearance solution.

Each solution is re-checked with the package's own forward kinematics and a
SceneGraph distance query before it is accepted; when none is, the problem is
relaxed step by step to say which family of constraints is to blame.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from shunjun_drake.kinematics import forward_kinematics, joint_axes_in_A
from shunjun_drake.planning.collision import pairs_within
from shunjun_drake.planning.ik_problem import IkOptions, aimed_distance_m, solve_once
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.techniques import TechniqueSpec, technique_spec

log = logging.getLogger(__name__)


@dataclass
class StrikePosture:
    """A converged, re-checked strike posture."""
    technique: str
    side: str
    target_A: np.ndarray
    q_true: np.ndarray                 # the plant's joint angles [rad]
    q_servo: np.ndarray                # servo angles [rad]
    contact_point_A: np.ndarray        # on the shinai's axis, nearest the target centre [m]
    contact_from_tip_m: float          # where along the shinai, from the tip [m]
    contact_error_m: float             # |achieved - aimed contact distance| in the model [m]
    axis_angle_deg: float              # shinai direction from the technique's nominal [deg]
    min_clearance_m: float             # nearest unfiltered pair [m]
    clearance_pair: tuple | None
    cost: float
    start: str                         # which start converged to it
    solve_time_s: float
    attempts: list = field(default_factory=list)


@dataclass
class IkFailure:
    """Why no strike posture was found."""
    technique: str
    side: str
    reason: str                        # out_of_reach | orientation | collision
    message: str
    infeasible_constraints: list[str] = field(default_factory=list)
    attempts: list = field(default_factory=list)
    solve_time_s: float = 0.0


#: A solution SNOPT did not certify is still re-checked when every constraint holds
#: to this (constraint units: m for distances, cosines for cones; 1e-3 ~ 2.6 deg at
#: a 35 deg cone edge, less than the cones' own slack).
ACCEPT_TOLERANCE = 1e-3
#: The re-check lets the joint angles pass their limits by this (solver rounding) [rad].
LIMIT_TOLERANCE_RAD = 1e-7
#: ... the contact distance be off by the constraint's own tolerance plus this [m] ...
CONTACT_EDGE_SLACK_M = 5e-4
#: ... the contact lie this far past either end of the valid part [m] ...
VALID_PART_SLACK_M = 1e-3
#: ... and the nearest pair come this much inside the clearance (the minimum-distance
#: constraint's smoothing lets it) [m].
CLEARANCE_SLACK_M = 1e-3
#: The name of the start that is the last strike's posture of the technique and side
#: (the planner's first start, when there is one).
PREVIOUS_START = "previous"
#: The re-check lists every pair within this of each other (the active-set clearance
#: reuses the list: its rounds look within the clearance plus their margins, 6 and 14 mm
#: by default); none listed counts as this far [m]. (At 5 cm the query cost twice as much.)
NEAR_PAIRS_M = 0.015
#: A failure names the constraints violated by more than this (constraint units).
DIAGNOSE_TOLERANCE = 1e-4
#: A failure's relaxed problems are solved from this many of the starts.
DIAGNOSE_STARTS = 3


def _verify(model: PlanningModel, spec: TechniqueSpec, target_A, q_true, options: IkOptions):
    """Re-check a solution with the package's FK and a SceneGraph query: (ok, figures, why)."""
    robot = model.robot
    L4 = robot.wrist_to_tip_m
    p, R = forward_kinematics(q_true, robot.lengths3_m)
    wrist, axis = p[4], R[5][:, 2]
    C = np.asarray(target_A, float)
    d_aim = aimed_distance_m(model, spec, options)
    s = float((C - wrist) @ axis)                       # along the shinai from the wrist
    foot = wrist + s * axis
    if spec.contact == "tip":
        tip = wrist + L4 * axis
        err = abs(float(np.linalg.norm(C - tip)) - d_aim)
        from_tip = 0.0
        contact = tip
    else:
        err = abs(float(np.linalg.norm(C - foot)) - d_aim)
        from_tip = L4 - s
        contact = foot
    figures = dict(contact_point_A=contact, contact_from_tip_m=from_tip, contact_error_m=err,
                   axis_angle_deg=float(np.degrees(np.arccos(np.clip(
                       axis @ np.asarray(spec.axis_A), -1, 1)))))
    tol = LIMIT_TOLERANCE_RAD
    if not (np.all(q_true >= model.lower_true - tol) and np.all(q_true <= model.upper_true + tol)):
        return False, figures, "joint limits"
    # The constraint allows depth_tolerance_m; a solution on its edge is not a failure.
    if err > max(options.verify_tolerance_m, options.depth_tolerance_m + CONTACT_EDGE_SLACK_M):
        return False, figures, f"contact distance off by {err * 1e3:.2f} mm"
    slack = VALID_PART_SLACK_M
    if spec.contact != "tip" and not (robot.valid_part_m - slack >= from_tip >= -slack):
        return False, figures, f"contact {from_tip * 1e3:.0f} mm from the tip, off the valid part"
    near = [(float(d), ids) for d, _, ids in model.close_pairs(q_true, spec.target, NEAR_PAIRS_M)]
    dmin, ids = min(near, key=lambda p: p[0]) if near else (NEAR_PAIRS_M, None)
    pair = model.pair_names(ids) if ids is not None else None
    # near_pairs: every pair within NEAR_PAIRS_M, for the active-set clearance to reuse.
    figures.update(min_clearance_m=dmin, clearance_pair=pair, near_pairs=near)
    if dmin < options.clearance_m - CLEARANCE_SLACK_M:
        return False, figures, f"{pair} only {dmin * 1e3:.1f} mm apart"
    return True, figures, ""


def toward_target(model: PlanningModel, spec: TechniqueSpec, target_A, q_true,
                  options: IkOptions) -> np.ndarray:
    """The posture one linearised step from q_true (true angles) puts the aimed contact
    on target_A: the shinai's point nearest the target (a thrust's tip) moved, by the
    least joint motion (the point's Jacobian's pseudo-inverse), to the aimed distance
    from the target's centre; inside the joint limits. A start's guess of where the
    solve goes: the pairs near it are the ones the strike posture brings close."""
    robot = model.robot
    L4 = robot.wrist_to_tip_m
    p, R = forward_kinematics(np.asarray(q_true, float), robot.lengths3_m)
    wrist, axis = p[4], R[5][:, 2]
    C = np.asarray(target_A, float)
    d_aim = aimed_distance_m(model, spec, options)
    if spec.contact == "tip":
        point = wrist + L4 * axis
        move = C - d_aim * axis - point
    else:
        s = float(np.clip((C - wrist) @ axis, L4 - robot.valid_part_m, L4))
        point = wrist + s * axis
        off = C - point
        dist = float(np.linalg.norm(off))
        move = off * (1.0 - d_aim / dist) if dist > 0 else np.zeros(3)
    # Column n: joint n's axis crossed with the lever from it (np.cross costs 30 us here).
    w, r = joint_axes_in_A(R), point - p[:5]
    J = (w[:, [1, 2, 0]] * r[:, [2, 0, 1]] - w[:, [2, 0, 1]] * r[:, [1, 2, 0]]).T   # (3, 5)
    try:
        step = J.T @ np.linalg.solve(J @ J.T, move)             # the least-norm step
    except np.linalg.LinAlgError:
        step = np.linalg.lstsq(J, move, rcond=None)[0]
    return np.minimum(np.maximum(np.asarray(q_true, float) + step, model.lower_true),
                      model.upper_true)


def solve_strike_posture(model: PlanningModel, technique: str, target_A, *, side: str,
                         starts: list[tuple[str, np.ndarray]],
                         options: IkOptions | None = None,
                         spec: TechniqueSpec | None = None) -> StrikePosture | IkFailure:
    """Find a strike posture for `technique` from `side` at target_A (A frame, m).

    Args:
        starts: (name, true joint angles) initial guesses, best first.

    Returns:
        the best re-checked posture over the starts, or an IkFailure saying why.

    `spec` replaces the technique's own (e.g. one thrust direction of a tsuki).
    """
    options = options or IkOptions()
    spec = spec or technique_spec(technique, side)
    target_A = np.asarray(target_A, float)
    t0 = time.perf_counter()
    best, attempts, last_prog, last_result = None, [], None, None

    def consider(name, q0, collision, relaxed_first=False):
        q0 = np.asarray(q0, float)
        if relaxed_first:
            # The same problem without clearance first (~3 ms): its solution has the
            # shinai on the target, often folded into the arm or the stand, and the
            # clearance problem started there only has to back out of that.
            _, relaxed, q_relaxed = solve_once(model, spec, target_A, q0, options,
                                                collision=False)
            if not relaxed.is_success():
                attempts.append(dict(start=name, collision_constraint=False, success=False,
                                     why=str(relaxed.get_solution_result()), cost=math.nan))
                return
            q0, name = q_relaxed, f"{name}+relaxed"
        prog, result, q = solve_once(model, spec, target_A, q0, options,
                                      collision=collision)
        accept_if_ok(name, prog, result, q, collision)

    def accept_if_ok(name, prog, result, q, collision):
        nonlocal best, last_prog, last_result
        if collision:
            last_prog, last_result = prog, result
        ok, figures = result.is_success(), {}
        why = str(result.get_solution_result())
        if not ok and not result.GetInfeasibleConstraintNames(prog, ACCEPT_TOLERANCE):
            ok = True          # met within the tolerance: the re-check decides
        if ok:
            ok, figures, why = _verify(model, spec, target_A, q, options)
        attempts.append(dict(start=name, collision_constraint=collision, success=ok, why=why,
                             cost=float(result.get_optimal_cost())))
        if ok and (best is None or result.get_optimal_cost() < best[0]):
            best = (float(result.get_optimal_cost()), name, q, figures)
        return ok, figures

    def consider_active_set(name, q0):
        """Clearance as an active set: solve without it; if that posture is clear it is
        the clearance problem's solution too. Else constrain, pair by pair, the pairs
        near the relaxed posture (one cheap distance query each per iteration, where
        the minimum-distance constraint queries every pair), adding any pair the
        re-check finds too close. A start that is itself near an obstacle (the last
        kote, folded by the stand), or the last strike's posture whose linearised step
        toward the target is (`toward_target`: the last kote's shinai onto the forearm
        beside the new kote), goes straight to the pairs near either, solved from the
        step. The first round
        lists the pairs within active_set_first_margin_m, the later ones those within
        active_set_margin_m of the clearance."""
        q0 = np.asarray(q0, float)
        reach = options.clearance_m + options.active_set_margin_m

        first = options.clearance_m + options.active_set_first_margin_m

        def near(q, figures, reach=reach):
            """The pairs within reach at q: from the re-check's query when it got there."""
            if "near_pairs" in figures and reach <= NEAR_PAIRS_M:
                return {ids for d, ids in figures["near_pairs"] if d <= reach}
            return {ids for _, _, ids in model.close_pairs(q, spec.target, reach)}

        # The pairs near the start (within either reach: the first round's list when the
        # start is near something) and, from the last strike's posture (a neighbouring
        # target), near the posture a linearised step toward the target predicts
        # (toward_target: what the strike posture brings close), from the path check's
        # broad phase. With either, the first round starts at the predicted posture.
        # (From the generic starts, farther off, the step draws kotes onto the forearm's
        # clearance: 3 of 20 simulated kotes slid off into it.)
        at_start = pairs_within(model, q0, spec.target, max(reach, first))
        q1, ahead = q0, set()
        if name == PREVIOUS_START:
            q1 = toward_target(model, spec, target_A, q0, options)
            ahead = {ids for _, ids in pairs_within(model, q1, spec.target, first)}
        pairs = {ids for d, ids in at_start if d <= reach} | ahead
        guess = q0
        if pairs:
            pairs = {ids for d, ids in at_start if d <= first} | ahead
            guess = q1
        else:
            prog, relaxed, q_r = solve_once(model, spec, target_A, q0, options,
                                             collision=False)
            ok, figures = accept_if_ok(f"{name} (clear unconstrained)", prog, relaxed, q_r,
                                       False)
            if ok or "min_clearance_m" not in figures:   # done, or failed before clearance
                return
            pairs = near(q_r, figures, first)
            guess = q_r
        for _ in range(options.active_set_rounds):
            prog, result, q = solve_once(model, spec, target_A, q0, options, collision=True,
                                          pairs=sorted(pairs, key=lambda p: (p[0].get_value(),
                                                                             p[1].get_value())),
                                          guess=guess)
            ok, figures = accept_if_ok(f"{name} ({len(pairs)} pairs)", prog, result, q, True)
            if ok:
                return
            new = near(q, figures) - pairs
            if not new:
                return
            pairs |= new
            guess = q

    for name, q0 in starts[:options.max_starts]:
        consider_active_set(name, q0)
        if best is not None:
            break
    # Should that fail: every pair at once (the minimum-distance constraint), from
    # each start, then from each start's no-clearance solution.
    if best is None:
        for name, q0 in starts[:options.max_starts]:
            consider(name, q0, collision=True)
            if best is not None:
                break
    # None converged clear: start each again from its no-clearance solution (the
    # opponent close in, where kote folds the elbow near the arm and the stand).
    if best is None:
        for name, q0 in starts[:options.max_relaxed_starts]:
            consider(name, q0, collision=True, relaxed_first=True)
            if best is not None:
                break
    elapsed = time.perf_counter() - t0
    if best is not None:
        cost, name, q, fig = best
        return StrikePosture(technique, side, target_A, q, model.to_servo(q),
                             fig["contact_point_A"], fig["contact_from_tip_m"],
                             fig["contact_error_m"], fig["axis_angle_deg"],
                             fig["min_clearance_m"], fig["clearance_pair"], cost, name,
                             elapsed, attempts)
    return _diagnose(model, spec, target_A, starts, options, last_prog, last_result, attempts,
                     t0)


def _diagnose(model, spec, target_A, starts, options, prog, result, attempts, t0) -> IkFailure:
    """Relax the problem step by step to say which family of constraints is to blame."""
    names = []
    if prog is not None and result is not None:
        try:
            names = list(result.GetInfeasibleConstraintNames(prog, DIAGNOSE_TOLERANCE))
        except RuntimeError:
            names = []
    reason = "collision"
    for relaxed, label in (((False, False), "out_of_reach"), ((True, False), "orientation")):
        ok = False
        for _, q_start in starts[:DIAGNOSE_STARTS]:
            _, res, _ = solve_once(model, spec, target_A, np.asarray(q_start, float), options,
                                    orientation=relaxed[0], collision=relaxed[1], cost=False)
            if res.is_success():
                ok = True
                break
        if not ok:
            reason = label
            break
    dist = float(np.linalg.norm(target_A))
    reach = model.robot.reach_m
    message = {
        "out_of_reach": (f"{spec.technique} target at {np.round(target_A, 3).tolist()} m in A "
                         f"({dist:.3f} m from the shoulder) cannot be touched with the "
                         f"{'tip' if spec.contact == 'tip' else 'valid part'} of the shinai "
                         f"(reach {reach:.3f} m to the tip) within the joint limits"),
        "orientation": (f"{spec.technique} target at {np.round(target_A, 3).tolist()} m is "
                        f"reachable, but not with the shinai in the {spec.technique} cones "
                        f"(direction {spec.axis_cone_deg} deg, side {spec.normal_cone_deg} deg)"
                        f" from side {spec.side!r}"),
        "collision": (f"{spec.technique} target at {np.round(target_A, 3).tolist()} m can be "
                      f"struck only by touching an obstacle (clearance "
                      f"{options.clearance_m * 1e3:.0f} mm) from side {spec.side!r}"),
    }[reason]
    return IkFailure(spec.technique, spec.side, reason, message, names, attempts,
                     time.perf_counter() - t0)
