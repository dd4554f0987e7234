"""One strike-posture IK problem on the planning plant, and one SNOPT solve of it.

`IkProgram` is a Drake `InverseKinematics` problem built once per model, technique
spec, options and mode (`ik_program` keeps them) and re-posed for each target and
start; `solve_once` solves it once (ik.py searches over starts with it):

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

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pydrake.symbolic as sym
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import SnoptSolver, SolverOptions

from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.techniques import TechniqueSpec

#: The target's centre sits on the shinai's swing side (-y of S) by at least this
#: fraction of the aimed contact distance.
SWING_SIDE_FRACTION = 0.5
#: SNOPT's check of the derivatives at the start (-1: none; the default, 0, costs one
#: more evaluation per solve and leaves the iterates as they are).
SNOPT_VERIFY_LEVEL = -1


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
    # ... the first round those nearer than the clearance plus this [m] (SNOPT moves
    # the arm more than that margin: the pairs it then brings too close are the
    # rounds after; this wider first list spares most of them).
    active_set_first_margin_m: float = 0.01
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
    """The seed's w (|wrist - C| - l*)^2 (true angles), as a symbolic cost.

    The wrist depends on the first three joints only: with c_i, s_i of
    theta_i, wrist = L01 (0, -s0, c0) + L23 Rx(theta0) (s1 s2, -c1 s2, c2).
    Drake evaluates and differentiates the expression itself: no Python call at
    SNOPT's iterations (a callback with the analytic gradient cost ~1/3 more CPU
    per solve, for the same solutions).
    """

    def __init__(self, model: PlanningModel, target_A, length_m: float, weight: float):
        self._l01 = float(model.robot.upper_arm_m)
        self._l23 = float(model.robot.lower_arm_m)
        self._l = float(length_m)
        self._w = float(weight)
        self.set_target(target_A)

    def set_target(self, target_A) -> None:
        """Aim the term at another target (A frame) [m]."""
        self._C = [float(v) for v in target_A]

    def expression(self, q):
        """The term as a symbolic expression of the decision variables q (the target
        set now a constant in it). Its gradient is singular with the wrist on the
        target's centre, which no posture the problem can reach puts it at (the
        target lies on the shinai, l* ~ 0.3 m from the wrist)."""
        a, b, C = self._l01, self._l23, self._C
        c0, s0 = sym.cos(q[0]), sym.sin(q[0])
        c1, s1 = sym.cos(q[1]), sym.sin(q[1])
        c2, s2 = sym.cos(q[2]), sym.sin(q[2])
        u0, u1, u2 = s1 * s2, -c1 * s2, c2
        r = (b * u0 - C[0], -a * s0 + b * (c0 * u1 - s0 * u2) - C[1],
             a * c0 + b * (s0 * u1 + c0 * u2) - C[2])
        e = sym.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) - self._l
        return self._w * (e * e)


def _add_orientation(ik: InverseKinematics, model: PlanningModel, spec: TechniqueSpec,
                     tag: str) -> list:
    """The technique's cones: the shinai's direction, the swing side, and for cylinder
    targets a normal perpendicular to the cylinder; their bindings."""
    A, S = model.arm_base_frame, model.shinai_frame
    b = ik.AddAngleBetweenVectorsConstraint(S, [0, 0, 1], A, list(spec.axis_A), 0.0,
                                            math.radians(spec.axis_cone_deg))
    b.evaluator().set_description(f"{tag}: shinai direction within {spec.axis_cone_deg} deg")
    out = [b]
    if spec.contact == "tip":
        return out
    b = ik.AddAngleBetweenVectorsConstraint(S, [0, -1, 0], A, list(spec.normal_A), 0.0,
                                            math.radians(spec.normal_cone_deg))
    b.evaluator().set_description(f"{tag}: strike side within {spec.normal_cone_deg} deg")
    out.append(b)
    axis = model.target_axis_A(spec.target)
    if axis is not None:
        t = math.radians(spec.perpendicular_tolerance_deg)
        b = ik.AddAngleBetweenVectorsConstraint(S, [0, -1, 0], A, list(axis),
                                                math.pi / 2 - t, math.pi / 2 + t)
        b.evaluator().set_description(f"{tag}: lands on the side of the "
                                      f"{spec.target} cylinder")
        out.append(b)
    return out


def _add_on_target(ik: InverseKinematics, model: PlanningModel, spec: TechniqueSpec,
                   target_A, options: IkOptions, tag: str) -> list:
    """The constraints that put the target's centre at the aimed contact; their bindings."""
    A, S = model.arm_base_frame, model.shinai_frame
    robot = model.robot
    L4, v = robot.wrist_to_tip_m, robot.valid_part_m
    d = aimed_distance_m(model, spec, options)
    tol = options.depth_tolerance_m
    if spec.contact == "tip":
        lat = options.tsuki_lateral_m
        b = ik.AddPositionConstraint(A, target_A, S, [-lat, -lat, L4 + d - tol],
                                     [lat, lat, L4 + d + tol])
        b.evaluator().set_description(f"{tag}: tip {d * 1e3:.1f} mm short of the men centre, "
                                      f"on the thrust line")
        return [b]
    b1 = ik.AddPointToLineDistanceConstraint(A, target_A, S, [0, 0, L4], [0, 0, 1],
                                             d - tol, d + tol)
    b1.evaluator().set_description(f"{tag}: shinai axis {d * 1e3:.1f} mm from the "
                                   f"{spec.target} centre")
    lat = options.lateral_fraction * d
    z_lo = L4 - v + options.root_margin_m
    z_hi = L4 - options.tip_margin_m
    b2 = ik.AddPositionConstraint(A, target_A, S, [-lat, SWING_SIDE_FRACTION * d, z_lo],
                                  [lat, d + tol, z_hi])
    b2.evaluator().set_description(f"{tag}: {spec.target} under the valid part, on the "
                                   f"swing side")
    return [b1, b2]


#: The clearance of an IkProgram: none, the minimum-distance constraint over every
#: pair, or one distance constraint per pair listed at each solve.
CLEARANCES = ("none", "all", "pairs")


class IkProgram:
    """One strike-posture IK problem on the planning plant, built once and re-posed.

    What depends only on the scene, the technique's spec and the options is built
    once: the joint limits less a margin, the technique's cones, the clearance
    (`AddMinimumDistanceLowerBoundConstraint` over every pair the target's
    collision-filtered context keeps, for clearance "all") and, for a thrust, the
    twists' pull toward 0. What a solve changes is replaced at each `solve`: the
    on-target constraints (their point is the target), the listed pairs'
    `AddDistanceConstraint` (clearance "pairs"), the wrist term (a symbolic cost with
    the target in it) and the pull toward the start. The
    constraints and costs are put back in one order (on target, cones, clearance,
    pairs; wrist, start, twists), so a re-posed program is the very program a fresh
    one is: the same solution. Building one costs about as much as a solve (~0.5 ms);
    `ik_program` keeps them per model.
    """

    def __init__(self, model: PlanningModel, spec: TechniqueSpec, options: IkOptions, *,
                 orientation: bool = True, clearance: str = "all", cost: bool = True):
        if clearance not in CLEARANCES:
            raise ValueError(f"clearance {clearance!r}; use one of {CLEARANCES}")
        self.model, self.spec, self.options = model, spec, options
        self.clearance, self.cost = clearance, cost
        self._tag = tag = f"{spec.technique}/{spec.side}"
        ctx = model.plant_context(spec.target if clearance != "none" else None)
        ik = InverseKinematics(model.plant, ctx, with_joint_limits=False)
        m = options.limit_margin_rad
        ik.get_mutable_prog().AddBoundingBoxConstraint(
            model.lower_true + m, model.upper_true - m, ik.q()).evaluator().set_description(
            f"joint limits less {m} rad")
        # The cones and the clearance come after the on-target constraints, as they are
        # posed: each solve takes them off and adds them back behind the new ones.
        self._static = _add_orientation(ik, model, spec, tag) if orientation else []
        if clearance == "all":
            b = ik.AddMinimumDistanceLowerBoundConstraint(options.clearance_m,
                                                          options.influence_m)
            b.evaluator().set_description(f"{tag}: clearance {options.clearance_m * 1e3:.0f} "
                                          f"mm from obstacles and the arm itself")
            self._static.append(b)
        self.ik, self.prog, self.q = ik, ik.get_mutable_prog(), ik.q()
        self._wrist, self._twist = None, []
        if cost:
            L4, v = model.robot.wrist_to_tip_m, model.robot.valid_part_m
            d = aimed_distance_m(model, spec, options)
            ell = L4 + d if spec.contact == "tip" else math.hypot(L4 - v / 2, d)
            self._wrist = WristCost(model, np.zeros(3), ell, options.wrist_weight)
            if spec.contact == "tip" and options.tsuki_twist_weight > 0:
                n = len(self.q)
                W = np.zeros((n, n))
                W[1, 1] = W[3, 3] = options.tsuki_twist_weight
                b = self.prog.AddQuadraticErrorCost(W, np.zeros(n), self.q)
                b.evaluator().set_description("tsuki: twists toward 0")
                self._twist = [b]
        self._posed_constraints, self._posed_costs = [], []
        self._pair_constraints = {}
        self._solver = SnoptSolver()
        self._solver_options = SolverOptions()
        sid = self._solver.solver_id()
        self._solver_options.SetOption(sid, "Major iterations limit", options.major_iterations)
        self._solver_options.SetOption(sid, "Major optimality tolerance",
                                       options.optimality_tolerance)
        self._solver_options.SetOption(sid, "Verify level", SNOPT_VERIFY_LEVEL)

    def pose(self, target_A, q0, pairs=()) -> None:
        """Replace the target, the start the cost pulls toward, and the listed pairs."""
        if pairs and self.clearance != "pairs":
            raise ValueError("pairs are listed only for clearance 'pairs'")
        prog, ik, options = self.prog, self.ik, self.options
        # Off come the posed constraints and everything behind them, and the quadratic
        # costs; on again in the order a fresh program has them.
        for b in self._posed_constraints + self._static:
            prog.RemoveConstraint(b)
        for b in self._posed_costs + self._twist:
            prog.RemoveCost(b)
        target_A = np.asarray(target_A, float)
        on_target = _add_on_target(ik, self.model, self.spec, target_A, options, self._tag)
        for b in self._static:
            prog.AddConstraint(b)
        listed = []
        for ids in pairs:
            c = self._pair_constraints.get(ids)
            if c is None:
                # A pair's constraint depends on nothing a solve changes: made at its
                # first listing, put back in at the next ones.
                a, b = self.model.pair_names(ids)
                c = ik.AddDistanceConstraint(ids, options.clearance_m, np.inf)
                c.evaluator().set_description(f"{self._tag}: {a} clear of {b} by "
                                              f"{options.clearance_m * 1e3:.0f} mm")
                self._pair_constraints[ids] = c
            else:
                prog.AddConstraint(c)
            listed.append(c)
        self._posed_constraints, self._posed_costs = on_target + listed, []
        if self.cost:
            self._wrist.set_target(target_A)
            # A symbolic cost: Drake evaluates it without a Python call per iteration
            # (~1/3 less CPU per solve than the callback, the same solutions).
            wrist = prog.AddCost(self._wrist.expression(self.q))
            wrist.evaluator().set_description("seed wrist term")
            self._posed_costs = [wrist, prog.AddQuadraticErrorCost(
                options.posture_weight * np.eye(len(self.q)), np.asarray(q0, float), self.q)]
            for b in self._twist:
                prog.AddCost(b)

    def solve(self, target_A, q0, *, pairs=(), guess=None):
        """One SNOPT solve (from `guess`, default q0; the posture term pulls toward q0).
        Returns (prog, result, q); prog is this program, re-posed at its next solve."""
        self.pose(target_A, q0, pairs)
        guess = np.asarray(q0 if guess is None else guess, float)
        self.prog.SetInitialGuess(self.q, guess)
        result = self._solver.Solve(self.prog, guess, self._solver_options)
        return self.prog, result, result.GetSolution(self.q)


def ik_program(model: PlanningModel, spec: TechniqueSpec, options: IkOptions, *,
               orientation: bool = True, clearance: str = "all",
               cost: bool = True) -> IkProgram:
    """The IkProgram of this model, spec, options and mode, built at its first use and
    kept with the model (a new scene is a new PlanningModel: its programs go with it)."""
    # IkOptions holds scalars only: its fields' values are the key (astuple's deep copy
    # cost ~0.15 ms a plan).
    key = (spec, tuple(getattr(options, f.name) for f in dataclasses.fields(options)),
           orientation, clearance, cost)
    programs = model.__dict__.setdefault("_ik_programs", {})
    if key not in programs:
        programs[key] = IkProgram(model, spec, options, orientation=orientation,
                                  clearance=clearance, cost=cost)
    return programs[key]


def solve_once(model, spec, target_A, q0, options, *, orientation=True, collision=True,
               cost=True, pairs=None, guess=None, fresh=False):
    """One SNOPT solve (from `guess`, default q0; the posture term pulls toward q0).
    collision: the minimum-distance constraint over every pair; or, with `pairs`
    [(id a, id b)], one distance constraint per listed pair. The model's IkProgram
    for the mode is re-posed (`fresh`: a new one, built for this solve alone)."""
    clearance = "pairs" if pairs is not None else "all" if collision else "none"
    kw = dict(orientation=orientation, clearance=clearance, cost=cost)
    program = (IkProgram(model, spec, options, **kw) if fresh else
               ik_program(model, spec, options, **kw))
    return program.solve(target_A, q0, pairs=tuple(pairs or ()), guess=guess)
