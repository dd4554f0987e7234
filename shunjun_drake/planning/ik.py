"""The strike posture by constrained inverse kinematics on the planning plant.

`solve_strike_posture` poses one Drake `InverseKinematics` problem per start:

* **on target** -- the target's centre C lies at the aimed distance from the
  shinai's axis (`AddPointToLineDistanceConstraint`: target radius + shinai
  radius - `depth_m`, so the contact registers in simulation), and the foot of
  that distance lies on the valid part (`AddPositionConstraint` of C in the
  shinai frame S: z within the valid part, C on the swing side -y of S). For
  tsuki the tip itself sits `depth_m` inside the men, on the thrust line;
* **technique** -- the shinai's direction and the swing side in cones
  (`AddAngleBetweenVectorsConstraint`), and for cylinder targets a normal
  perpendicular to the cylinder;
* **clearance** -- from every pair the target's collision-filtered context
  keeps (our stand, camera, floor, the opponent's non-target parts, the arm
  itself; only the valid part may touch the target), as an active set: the
  problem is solved without it, and if that posture is clear it is the answer;
  else one `AddDistanceConstraint` per pair found near it (a cheap query each
  per iteration), adding pairs the re-check finds too close. Should that fail,
  `AddMinimumDistanceLowerBoundConstraint` over every pair at once;
* joint limits (the plant's, i.e. the controller's servo limits + offsets);
* cost: the seed's wrist term w (|wrist - C| - l*)^2, which keeps the wrist a
  shinai's length from the target so the arm does not lunge, plus a small
  pull toward the start posture.

Every constraint carries a description, so a failure names what was
infeasible. Each solution is re-checked with the package's own forward
kinematics and a SceneGraph distance query before it is accepted.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import SnoptSolver, SolverOptions

from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.techniques import TechniqueSpec, technique_spec

log = logging.getLogger(__name__)


@dataclass
class IkOptions:
    """Tuning of the strike-posture IK (SI units)."""
    # Aim this far into the target's surface, so the simulated contact registers [m].
    depth_m: float = 0.003
    # Allowed error of the aimed contact distance [m].
    depth_tolerance_m: float = 0.001
    # Keep the contact's foot this far from the tip [m] ...
    tip_margin_m: float = 0.012
    # ... and this far from where the valid part begins (the target's curvature
    # must not reach the shaft) [m].
    root_margin_m: float = 0.03
    # How far off the swing plane the target's centre may sit, as a fraction of
    # the contact distance (0.3 = 17 degrees).
    lateral_fraction: float = 0.3
    # Tsuki: the tip within this of the thrust line through the men's centre [m].
    tsuki_lateral_m: float = 0.004
    # Minimum distance to every obstacle (and between the arm's own links) [m].
    clearance_m: float = 0.004
    # Distance beyond the bound at which obstacles start to count [m].
    influence_m: float = 0.02
    # Weight of the seed's wrist term [1/m^2].
    wrist_weight: float = 100.0
    # Weight of the pull toward the start posture [1/rad^2].
    posture_weight: float = 0.01
    # Tsuki: weight of the pull of the twists (upper arm, forearm) toward 0, so the
    # strike posture is a thrust in the arm's pitch plane, not a twisted reach
    # round the side of the men [1/rad^2].
    tsuki_twist_weight: float = 1.0
    # Solve from at most this many starts.
    max_starts: int = 6
    # When no start converges clear, retry this many of them from their solution
    # without the clearance constraint.
    max_relaxed_starts: int = 6
    # Rounds of the active-set clearance (each adds the pairs found too close).
    active_set_rounds: int = 3
    # ... each constraining the pairs nearer than the clearance plus this [m].
    active_set_margin_m: float = 0.002
    # SNOPT's major iteration limit per start (a good start converges in < 30).
    major_iterations: int = 60
    # Keep the strike posture this far inside the joint limits [rad].
    limit_margin_rad: float = 0.02
    # SNOPT's major optimality tolerance (the cost need not be polished).
    optimality_tolerance: float = 1e-3
    # Accept a solution whose constraint residuals re-check within this [m].
    verify_tolerance_m: float = 0.002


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


def aimed_distance_m(model: PlanningModel, spec: TechniqueSpec, options: IkOptions) -> float:
    """Target centre to shinai axis (or tip) at the aimed contact [m]."""
    R = model.shapes[spec.target].radius_m
    if spec.contact == "tip":
        return R - options.depth_m
    return R + model.robot.shinai_radius_m - options.depth_m


class _WristCost:
    """The seed's w (|wrist - C| - l*)^2 with its analytic gradient (true angles).

    The wrist depends on the first three joints only: with c_i, s_i of
    theta_i, wrist = L01 (0, -s0, c0) + L23 Rx(theta0) (s1 s2, -c1 s2, c2).
    Closed form in scalars, because SNOPT calls it at every iteration.
    """

    def __init__(self, model: PlanningModel, target_A, length_m: float, weight: float):
        self._l01 = float(model.robot.upper_arm_m)
        self._l23 = float(model.robot.lower_arm_m)
        self._C = [float(v) for v in target_A]
        self._l = float(length_m)
        self._w = float(weight)

    def wrist_and_jacobian(self, q):
        c0, s0 = math.cos(q[0]), math.sin(q[0])
        c1, s1 = math.cos(q[1]), math.sin(q[1])
        c2, s2 = math.cos(q[2]), math.sin(q[2])
        a, l = self._l01, self._l23
        u0, u1, u2 = s1 * s2, -c1 * s2, c2
        w = (l * u0, -a * s0 + l * (c0 * u1 - s0 * u2), a * c0 + l * (s0 * u1 + c0 * u2))
        # d/dtheta0: rotate about x
        d0 = (0.0, -a * c0 + l * (-s0 * u1 - c0 * u2), -a * s0 + l * (c0 * u1 - s0 * u2))
        du1 = (c1 * s2, s1 * s2, 0.0)
        d1 = (l * du1[0], l * (c0 * du1[1] - s0 * du1[2]), l * (s0 * du1[1] + c0 * du1[2]))
        du2 = (s1 * c2, -c1 * c2, -s2)
        d2 = (l * du2[0], l * (c0 * du2[1] - s0 * du2[2]), l * (s0 * du2[1] + c0 * du2[2]))
        return w, (d0, d1, d2)

    def value_and_gradient(self, q):
        w, (d0, d1, d2) = self.wrist_and_jacobian(q)
        r = (w[0] - self._C[0], w[1] - self._C[1], w[2] - self._C[2])
        dist = max(math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]), 1e-9)
        e = dist - self._l
        k = 2 * self._w * e / dist
        g = np.array([k * (r[0] * d[0] + r[1] * d[1] + r[2] * d[2]) for d in (d0, d1, d2)]
                     + [0.0, 0.0])
        return self._w * e * e, g

    def __call__(self, q):
        if q.dtype == object:
            f, g = self.value_and_gradient(ExtractValue(q).ravel())
            return AutoDiffXd(f, g @ ExtractGradient(q))
        return self.value_and_gradient(np.asarray(q, float))[0]


def _add_constraints(ik: InverseKinematics, model: PlanningModel, spec: TechniqueSpec,
                     target_A: np.ndarray, options: IkOptions, *, orientation: bool = True,
                     collision: bool = True) -> None:
    A, S = model.arm_base_frame, model.shinai_frame
    robot = model.robot
    L4, v = robot.wrist_to_tip_m, robot.valid_part_m
    d = aimed_distance_m(model, spec, options)
    tol = options.depth_tolerance_m
    tag = f"{spec.technique}/{spec.side}"
    if spec.contact == "tip":
        lat = options.tsuki_lateral_m
        b = ik.AddPositionConstraint(A, target_A, S, [-lat, -lat, L4 + d - tol],
                                     [lat, lat, L4 + d + tol])
        b.evaluator().set_description(f"{tag}: tip {d * 1e3:.1f} mm short of the men centre, "
                                      f"on the thrust line")
    else:
        b = ik.AddPointToLineDistanceConstraint(A, target_A, S, [0, 0, L4], [0, 0, 1],
                                                d - tol, d + tol)
        b.evaluator().set_description(f"{tag}: shinai axis {d * 1e3:.1f} mm from the "
                                      f"{spec.target} centre")
        lat = options.lateral_fraction * d
        z_lo = L4 - v + options.root_margin_m
        z_hi = L4 - options.tip_margin_m
        b = ik.AddPositionConstraint(A, target_A, S, [-lat, 0.5 * d, z_lo], [lat, d + tol, z_hi])
        b.evaluator().set_description(f"{tag}: {spec.target} under the valid part, on the "
                                      f"swing side")
    if orientation:
        b = ik.AddAngleBetweenVectorsConstraint(S, [0, 0, 1], A, list(spec.axis_A), 0.0,
                                                math.radians(spec.axis_cone_deg))
        b.evaluator().set_description(f"{tag}: shinai direction within {spec.axis_cone_deg} deg")
        if spec.contact != "tip":
            b = ik.AddAngleBetweenVectorsConstraint(S, [0, -1, 0], A, list(spec.normal_A), 0.0,
                                                    math.radians(spec.normal_cone_deg))
            b.evaluator().set_description(f"{tag}: strike side within {spec.normal_cone_deg} deg")
            axis = model.target_axis_A(spec.target)
            if axis is not None:
                t = math.radians(spec.perpendicular_tolerance_deg)
                b = ik.AddAngleBetweenVectorsConstraint(S, [0, -1, 0], A, list(axis),
                                                        math.pi / 2 - t, math.pi / 2 + t)
                b.evaluator().set_description(f"{tag}: lands on the side of the "
                                              f"{spec.target} cylinder")
    if collision:
        b = ik.AddMinimumDistanceLowerBoundConstraint(options.clearance_m, options.influence_m)
        b.evaluator().set_description(f"{tag}: clearance {options.clearance_m * 1e3:.0f} mm "
                                      f"from obstacles and the arm itself")


#: A solution SNOPT did not certify is still re-checked when every constraint holds
#: to this (constraint units: m for distances, cosines for cones; 1e-3 ~ 2.6 deg at
#: a 35 deg cone edge, less than the cones' own slack).
_ACCEPT_TOLERANCE = 1e-3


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
    if not (np.all(q_true >= model.lower_true - 1e-7) and np.all(q_true <= model.upper_true + 1e-7)):
        return False, figures, "joint limits"
    # The constraint allows depth_tolerance_m; a solution on its edge is not a failure.
    if err > max(options.verify_tolerance_m, options.depth_tolerance_m + 5e-4):
        return False, figures, f"contact distance off by {err * 1e3:.2f} mm"
    if spec.contact != "tip" and not (robot.valid_part_m - 1e-3 >= from_tip >= -1e-3):
        return False, figures, f"contact {from_tip * 1e3:.0f} mm from the tip, off the valid part"
    near = [(float(d), ids) for d, _, ids in model.close_pairs(q_true, spec.target, 0.05)]
    dmin, ids = min(near, key=lambda p: p[0]) if near else (0.05, None)
    pair = model.pair_names(ids) if ids is not None else None
    # near_pairs: every pair within 5 cm, for the active-set clearance to reuse.
    figures.update(min_clearance_m=dmin, clearance_pair=pair, near_pairs=near)
    if dmin < options.clearance_m - 1e-3:
        return False, figures, f"{pair} only {dmin * 1e3:.1f} mm apart"
    return True, figures, ""


def _solve_once(model, spec, target_A, q0, options, *, orientation=True, collision=True,
                cost=True, pairs=None, guess=None):
    """One SNOPT solve (from `guess`, default q0; the posture term pulls toward q0).
    collision: the minimum-distance constraint over every pair; or, with `pairs`
    [(id a, id b)], one distance constraint per listed pair."""
    ctx = model.plant_context(spec.target if (collision or pairs) else None)
    ik = InverseKinematics(model.plant, ctx, with_joint_limits=False)
    m = options.limit_margin_rad
    ik.get_mutable_prog().AddBoundingBoxConstraint(
        model.lower_true + m, model.upper_true - m, ik.q()).evaluator().set_description(
        f"joint limits less {m} rad")
    _add_constraints(ik, model, spec, target_A, options, orientation=orientation,
                     collision=collision and pairs is None)
    for ids in pairs or ():
        a, b = model.pair_names(ids)
        ik.AddDistanceConstraint(ids, options.clearance_m, np.inf).evaluator().set_description(
            f"{spec.technique}/{spec.side}: {a} clear of {b} by "
            f"{options.clearance_m * 1e3:.0f} mm")
    prog = ik.get_mutable_prog()
    q = ik.q()
    if cost:
        L4, v = model.robot.wrist_to_tip_m, model.robot.valid_part_m
        d = aimed_distance_m(model, spec, options)
        ell = L4 + d if spec.contact == "tip" else math.hypot(L4 - v / 2, d)
        prog.AddCost(_WristCost(model, target_A, ell, options.wrist_weight), q).evaluator(
        ).set_description("seed wrist term")
        prog.AddQuadraticErrorCost(options.posture_weight * np.eye(len(q)), q0, q)
        if spec.contact == "tip" and options.tsuki_twist_weight > 0:
            W = np.zeros((len(q), len(q)))
            W[1, 1] = W[3, 3] = options.tsuki_twist_weight
            prog.AddQuadraticErrorCost(W, np.zeros(len(q)), q).evaluator().set_description(
                "tsuki: twists toward 0")
    guess = q0 if guess is None else guess
    prog.SetInitialGuess(q, guess)
    solver = SnoptSolver()
    opts = SolverOptions()
    opts.SetOption(solver.solver_id(), "Major iterations limit", options.major_iterations)
    opts.SetOption(solver.solver_id(), "Major optimality tolerance", options.optimality_tolerance)
    result = solver.Solve(prog, guess, opts)
    return prog, result, result.GetSolution(q)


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
            _, relaxed, q_relaxed = _solve_once(model, spec, target_A, q0, options,
                                                collision=False)
            if not relaxed.is_success():
                attempts.append(dict(start=name, collision_constraint=False, success=False,
                                     why=str(relaxed.get_solution_result()), cost=math.nan))
                return
            q0, name = q_relaxed, f"{name}+relaxed"
        prog, result, q = _solve_once(model, spec, target_A, q0, options,
                                      collision=collision)
        accept_if_ok(name, prog, result, q, collision)

    def accept_if_ok(name, prog, result, q, collision):
        nonlocal best, last_prog, last_result
        if collision:
            last_prog, last_result = prog, result
        ok, figures = result.is_success(), {}
        why = str(result.get_solution_result())
        if not ok and not result.GetInfeasibleConstraintNames(prog, _ACCEPT_TOLERANCE):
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
        kote, folded by the stand) goes straight to the pairs near it."""
        q0 = np.asarray(q0, float)
        reach = options.clearance_m + options.active_set_margin_m

        def near(q, figures):
            """The pairs within reach at q: from the re-check's query when it got there."""
            if "near_pairs" in figures:
                return {ids for d, ids in figures["near_pairs"] if d <= reach}
            return {ids for _, _, ids in model.close_pairs(q, spec.target, reach)}

        pairs = near(q0, {})
        guess = q0
        if not pairs:
            prog, relaxed, q_r = _solve_once(model, spec, target_A, q0, options,
                                             collision=False)
            ok, figures = accept_if_ok(f"{name} (clear unconstrained)", prog, relaxed, q_r,
                                       False)
            if ok or "min_clearance_m" not in figures:   # done, or failed before clearance
                return
            pairs = near(q_r, figures)
            guess = q_r
        for _ in range(options.active_set_rounds):
            prog, result, q = _solve_once(model, spec, target_A, q0, options, collision=True,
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
            names = list(result.GetInfeasibleConstraintNames(prog, 1e-4))
        except RuntimeError:
            names = []
    q0 = np.asarray(starts[0][1], float)
    reason, message = "collision", ""
    for relaxed, label in (((False, False), "out_of_reach"), ((True, False), "orientation")):
        ok = False
        for _, q_start in starts[:3]:
            _, res, _ = _solve_once(model, spec, target_A, np.asarray(q_start, float), options,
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
    del q0
    return IkFailure(spec.technique, spec.side, reason, message, names, attempts,
                     time.perf_counter() - t0)
