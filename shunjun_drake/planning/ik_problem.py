"""One strike-posture IK problem on the planning plant, and one SNOPT solve of it.

`solve_once` poses a Drake `InverseKinematics` problem (ik.py searches over starts
with it):

* **on target** -- the target's centre C lies at the aimed distance from the
  shinai's axis (`AddPointToLineDistanceConstraint`: target radius + shinai
  radius - `depth_m`, so the contact registers in simulation), and the foot of
  that distance lies on the valid part (`AddPositionConstraint` of C in the
  shinai frame S: z within the valid part, C on the swing side -y of S). For
  tsuki the tip itself sits `depth_m` inside the men, on the thrust line;
* **technique** -- the shinai's direction and the swing side in cones
  (`AddAngleBetweenVectorsConstraint`), and for cylinder targets a normal
  perpendicular to the cylinder;
* **clearance** -- `AddMinimumDistanceLowerBoundConstraint` over every pair the
  target's collision-filtered context keeps (our stand, camera, floor, the
  opponent's non-target parts, the arm itself; only the valid part may touch the
  target), or one `AddDistanceConstraint` per listed pair;
* joint limits (the plant's, i.e. the controller's servo limits + offsets), less
  a margin;
* cost: the seed's wrist term w (|wrist - C| - l*)^2, which keeps the wrist a
  shinai's length from the target so the arm does not lunge, plus a small
  pull toward the start posture.

Every constraint carries a description, so a failure names what was infeasible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import SnoptSolver, SolverOptions

from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.techniques import TechniqueSpec

#: The wrist term's distance floor, so its gradient stays finite at the target [m].
MIN_WRIST_DISTANCE_M = 1e-9
#: The target's centre sits on the shinai's swing side (-y of S) by at least this
#: fraction of the aimed contact distance.
SWING_SIDE_FRACTION = 0.5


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


def aimed_distance_m(model: PlanningModel, spec: TechniqueSpec, options: IkOptions) -> float:
    """Target centre to shinai axis (or tip) at the aimed contact [m]."""
    R = model.shapes[spec.target].radius_m
    if spec.contact == "tip":
        return R - options.depth_m
    return R + model.robot.shinai_radius_m - options.depth_m


class WristCost:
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
        a, b = self._l01, self._l23
        u0, u1, u2 = s1 * s2, -c1 * s2, c2
        w = (b * u0, -a * s0 + b * (c0 * u1 - s0 * u2), a * c0 + b * (s0 * u1 + c0 * u2))
        # d/dtheta0: rotate about x
        d0 = (0.0, -a * c0 + b * (-s0 * u1 - c0 * u2), -a * s0 + b * (c0 * u1 - s0 * u2))
        du1 = (c1 * s2, s1 * s2, 0.0)
        d1 = (b * du1[0], b * (c0 * du1[1] - s0 * du1[2]), b * (s0 * du1[1] + c0 * du1[2]))
        du2 = (s1 * c2, -c1 * c2, -s2)
        d2 = (b * du2[0], b * (c0 * du2[1] - s0 * du2[2]), b * (s0 * du2[1] + c0 * du2[2]))
        return w, (d0, d1, d2)

    def value_and_gradient(self, q):
        w, (d0, d1, d2) = self.wrist_and_jacobian(q)
        r = (w[0] - self._C[0], w[1] - self._C[1], w[2] - self._C[2])
        dist = max(math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]), MIN_WRIST_DISTANCE_M)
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


def add_constraints(ik: InverseKinematics, model: PlanningModel, spec: TechniqueSpec,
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
        b = ik.AddPositionConstraint(A, target_A, S, [-lat, SWING_SIDE_FRACTION * d, z_lo],
                                     [lat, d + tol, z_hi])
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


def solve_once(model, spec, target_A, q0, options, *, orientation=True, collision=True,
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
    add_constraints(ik, model, spec, target_A, options, orientation=orientation,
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
        prog.AddCost(WristCost(model, target_A, ell, options.wrist_weight), q).evaluator(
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
