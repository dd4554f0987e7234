"""Time parametrisation of a swing's geometric path under the servos' limits.

`TimeParametrizer` is our interface; `ToppraParametrizer` (the `toppra` package,
the default: the path itself with its exact derivatives, JointVelocityConstraint,
JointAccelerationConstraint, TOPPRA) and `DrakeToppraParametrizer`
(pydrake.multibody.optimization.Toppra, the stand-in when toppra fails
numerically) implement it. Both time a path from rest to rest;
`ToppraParametrizer.parametrize_through` also times one that passes a point of it
(the strike posture) at a set path speed, as two TOPP-RA problems that meet there.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import toppra.constraint as constraint
import toppra.solverwrapper
from pydrake.multibody.optimization import CalcGridPointsOptions, Toppra
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.errors import UnreachableTargetError
from shunjun_drake.planning.spline import HermiteSpline
from shunjun_drake.planning.toppra_steps import StagedTOPPRA
from shunjun_drake.robot import JOINT_NAMES

#: Gridpoints added either side of each path break, at this fraction of the uniform
#: spacing: TOPP-RA holds one path acceleration per step (short steps at a kink), and
#: a path's q'' at a break is the next piece's, so the point just before it checks the
#: piece that ends there (at 0.15 a blended swing broke its acceleration limits by up
#: to 13 % there and was stretched 7 % to fix it).
NEAR_BREAK_FRACTION = 0.002
#: Gridpoints closer than this fraction of the path interval are merged (toppra
#: divides by the spacing).
MIN_GRID_SPACING_FRACTION = 1e-6
#: Floor of the path speed sum a half-step's duration is divided by [1/s] (guards a
#: step that starts and ends at rest).
MIN_PATH_SPEED = 1e-12
#: toppra's LP solver for its two-variable problems.
SOLVER = "seidel"

# toppra's TOPPRA asks importlib which optional solvers are installed on every instance
# (~0.5 ms each, three per strike through the target); the answer does not change while
# the process runs.
toppra.solverwrapper.available_solvers = functools.lru_cache(maxsize=None)(
    toppra.solverwrapper.available_solvers)
#: Uniform gridpoints of the follow-through's TOPP-RA problem (a short stretch).
FOLLOW_THROUGH_GRIDPOINTS = 24
#: A path speed capped at the most the limits allow is this fraction of it (so both
#: TOPP-RA problems stay feasible through rounding).
VIA_SPEED_FRACTION = 0.995
#: Tries of the stretch before the via point (the requested speed, then the most the
#: stretch reaches from rest).
VIA_RETRIES = 2


class InfeasibleTimingError(UnreachableTargetError):
    """The limits admit no trajectory along the path (or the path breaks a limit)."""


class TimeParametrizer(Protocol):
    """Time-parametrise a geometric path q(s), s in [0, 1], from rest to rest."""
    name: str

    def parametrize(self, path: PiecewisePolynomial, velocity_limit: np.ndarray,
                    acceleration_limit: np.ndarray) -> PiecewisePolynomial:
        ...


class _DrakeGeometricPath:
    """A Drake PiecewisePolynomial (or a HermiteSpline) q(s) as a toppra geometric path
    (exact derivatives)."""

    def __init__(self, path: PiecewisePolynomial, interval=None, derivatives=None):
        # derivatives: (q', q'') of path, when already made (each costs ~0.1 ms).
        self._d = [path, *(derivatives or (path.derivative(1), path.derivative(2)))]
        self._interval = np.array(interval if interval is not None
                                  else [path.start_time(), path.end_time()], float)
        self._dof = path.rows()

    def __call__(self, ss, order: int = 0):
        scalar = np.ndim(ss) == 0
        vals = self._d[order].vector_values(np.atleast_1d(np.asarray(ss, float))).T
        return vals[0] if scalar else vals

    @property
    def dof(self) -> int:
        return self._dof

    @property
    def derivatives(self):
        """(q', q'') of the path, for another interval of it."""
        return self._d[1], self._d[2]

    @property
    def path_interval(self):
        return self._interval

    @property
    def waypoints(self):
        return None

    def eval(self, ss):
        return self(ss, 0)

    def evald(self, ss):
        return self(ss, 1)

    def evaldd(self, ss):
        return self(ss, 2)


def _gridpoints(path: PiecewisePolynomial, count: int,
                near_break: float = NEAR_BREAK_FRACTION, interval=None,
                extra=()) -> np.ndarray:
    """count uniform points over the path (or the interval (s0, s1) of it), plus every
    break of it (where q'' jumps) and a point near_break of the uniform spacing either
    side of each break: TOPP-RA's interpolated constraints hold one path acceleration
    over each step, so the steps next to a kink of the path are kept short (the swing
    loses ~1 % there, not ~5 %), and the piece that ends at a break is checked just
    before it. `extra` points are added as breaks are."""
    b = np.asarray(path.get_segment_times())
    if interval is not None:
        lo, hi = interval
        b = np.concatenate([[lo], b[(b > lo) & (b < hi)], [hi]])
    b = np.unique(np.concatenate([b, [x for x in extra if b[0] < x < b[-1]]]))
    h = (b[-1] - b[0]) / max(count - 1, 1)
    extra = np.concatenate([b - near_break * h, b + near_break * h])
    extra = extra[(extra > b[0]) & (extra < b[-1])]
    g = np.unique(np.concatenate([np.linspace(b[0], b[-1], count), b, extra]))
    keep = np.concatenate([[True], np.diff(g) > MIN_GRID_SPACING_FRACTION * (b[-1] - b[0])])
    g = g[keep]
    g[-1] = b[-1]
    return g


def timed_from_parameters(path: PiecewisePolynomial, grid, sd) -> HermiteSpline:
    """q(t) from a path q(s) and the path speed sd at gridpoints, constant s-acceleration
    between them (TOPP-RA's own parametrisation), as a cubic Hermite spline (a
    HermiteSpline) on the gridpoints and the midpoints between them: positions and
    velocities exact there."""
    grid, sd = np.asarray(grid, float), np.maximum(np.asarray(sd, float), 0.0)
    x = sd * sd
    ds = np.diff(grid)
    xm = 0.5 * (x[:-1] + x[1:])                       # x = sd^2 is linear in s
    sdm = np.sqrt(xm)
    t_half1 = ds / np.maximum(sd[:-1] + sdm, MIN_PATH_SPEED)    # 2 (ds/2) / (sd_i + sd_m)
    t_half2 = ds / np.maximum(sdm + sd[1:], MIN_PATH_SPEED)
    s = np.empty(2 * len(grid) - 1)
    s[0::2], s[1::2] = grid, grid[:-1] + 0.5 * ds
    v = np.empty_like(s)
    v[0::2], v[1::2] = sd, sdm
    dt = np.empty(len(s) - 1)
    dt[0::2], dt[1::2] = t_half1, t_half2
    t = np.concatenate([[0.0], np.cumsum(dt)])
    q = path.vector_values(s)
    qd = path.derivative(1).vector_values(s) * v
    return HermiteSpline(t, q.T, qd.T)


_TOPPRA_CONSTRAINTS: dict = {}


def _toppra_constraints(v: tuple, a: tuple) -> list:
    """toppra's joint velocity and acceleration constraints for limits (v, a), built once
    per pair of limits: their constructors format a description of every limit (~0.5 ms
    each) and the objects hold nothing that depends on the path."""
    key = (v, a)
    if key not in _TOPPRA_CONSTRAINTS:
        vv, aa = np.asarray(v), np.asarray(a)
        _TOPPRA_CONSTRAINTS[key] = [
            constraint.JointVelocityConstraint(np.stack([-vv, vv], axis=1)),
            constraint.JointAccelerationConstraint(
                np.stack([-aa, aa], axis=1),
                discretization_scheme=constraint.DiscretizationType.Interpolation)]
    return _TOPPRA_CONSTRAINTS[key]


@dataclass
class ToppraParametrizer:
    """TOPP-RA from the `toppra` package, run on the path itself (its exact
    derivatives, gridpoints at every break of it), rest to rest."""
    name: str = "toppra"
    # Uniform gridpoints of the TOPP-RA problem (the path's breaks are added).
    gridpoints: int = 64
    # ... and of the stretch before the via point of `parametrize_through` (its breaks
    # add three each, some 40 on a strike's swing; at 48 the planning benchmark's
    # contacts came 0.2 % sooner for a sixth more TOPP-RA stages).
    through_gridpoints: int = 32

    def parametrize(self, path, velocity_limit, acceleration_limit):
        v = np.asarray(velocity_limit, float)
        a = np.asarray(acceleration_limit, float)
        cons = _toppra_constraints(tuple(v.tolist()), tuple(a.tolist()))
        grid = _gridpoints(path, self.gridpoints)
        instance = StagedTOPPRA(cons, _DrakeGeometricPath(path), gridpoints=grid,
                               solver_wrapper=SOLVER)
        _, sd, _ = instance.compute_parameterization(0.0, 0.0)
        if sd is None or not np.all(np.isfinite(sd)):
            raise InfeasibleTimingError(
                f"toppra found no time parametrisation of the swing under velocity limits "
                f"{np.round(v, 3).tolist()} rad/s and acceleration limits "
                f"{np.round(a, 3).tolist()} rad/s^2 (joints {list(JOINT_NAMES)}); raise the "
                f"limits in the robot YAML or choose other waypoints")
        return timed_from_parameters(path, grid, sd)

    def parametrize_through(self, path, velocity_limit, acceleration_limit, s_via: float,
                            sd_via: float, speed_cap=None) -> tuple[HermiteSpline, float, int]:
        """From rest to rest along path, passing s_via at path speed sd_via (or the fastest
        the limits allow there: the most the stretch before it reaches from rest and the
        stretch after it can stop from). `speed_cap(s)` (optional) bounds the path speed
        at path parameters s before s_via (an array; inf: no bound). Returns (the timed
        swing, the path speed at s_via, the index of s_via among the swing's knots)."""
        v = np.asarray(velocity_limit, float)
        a = np.asarray(acceleration_limit, float)
        vel, acc = _toppra_constraints(tuple(v.tolist()), tuple(a.tolist()))
        s0, s1 = path.start_time(), path.end_time()
        geometric = _DrakeGeometricPath(path, (s_via, s1))
        derivatives = geometric.derivatives
        g2 = _gridpoints(path, FOLLOW_THROUGH_GRIDPOINTS, interval=(s_via, s1))
        after = StagedTOPPRA([vel, acc], geometric, gridpoints=g2, solver_wrapper=SOLVER)
        # At most the velocity limits at s_via, and the most the stretch after it can stop
        # from (its controllable set, computed when the speed asked for is more).
        qs = np.abs(derivatives[0].value(s_via).ravel())
        sd = min(float(sd_via), math.sqrt(float(np.min((v / np.maximum(qs, MIN_PATH_SPEED))
                                                       ** 2))) * VIA_SPEED_FRACTION)
        _, sd2, _ = after.compute_parameterization(sd, 0.0)
        if sd2 is None or not np.all(np.isfinite(sd2)):
            K = after.compute_controllable_sets(0.0, 0.0)
            sd = min(sd, math.sqrt(max(float(K[0, 1]), 0.0)) * VIA_SPEED_FRACTION)
        before_path = _DrakeGeometricPath(path, (s0, s_via), derivatives)
        g1 = _gridpoints(path, self.through_gridpoints, interval=(s0, s_via))
        first = vel
        if speed_cap is not None:
            cap = np.asarray(speed_cap(g1), float)
            sd = min(sd, float(cap[-1]))
            first = _CappedVelocity(vel, cap)
        before = StagedTOPPRA([first, acc], before_path, gridpoints=g1, solver_wrapper=SOLVER)
        for _ in range(VIA_RETRIES):
            _, sd1, _ = before.compute_parameterization(0.0, sd)
            if sd1 is not None and np.all(np.isfinite(sd1)):
                break
            # Not reachable from rest: the most that is, less a hair.
            L = before.compute_reachable_sets(0.0, 0.0)
            sd = math.sqrt(max(float(L[-1, 1]), 0.0)) * VIA_SPEED_FRACTION
        if sd2 is None or sd2[0] != sd:
            _, sd2, _ = after.compute_parameterization(sd, 0.0)
        if (sd1 is None or sd2 is None or not np.all(np.isfinite(sd1))
                or not np.all(np.isfinite(sd2))):
            raise InfeasibleTimingError(
                f"toppra found no time parametrisation of the swing through the target "
                f"(path speed {sd:.3f} at s = {s_via:.3f}) under velocity limits "
                f"{np.round(v, 3).tolist()} rad/s and acceleration limits "
                f"{np.round(a, 3).tolist()} rad/s^2")
        grid = np.concatenate([g1, g2[1:]])
        speeds = np.concatenate([sd1[:-1], [sd], sd2[1:]])
        return timed_from_parameters(path, grid, speeds), sd, 2 * (len(g1) - 1)


class _CappedVelocity(constraint.JointVelocityConstraint):
    """A JointVelocityConstraint's limits, and a path speed of at most cap[i] at the i-th
    gridpoint (inf: none)."""

    def __init__(self, base: constraint.JointVelocityConstraint, cap):
        constraint.LinearConstraint.__init__(self)      # the base's limits, not re-checked
        self.vlim, self.dof, self._format_string = base.vlim, base.dof, base._format_string
        self._x_max = np.square(np.asarray(cap, float))

    def compute_constraint_params(self, path, gridpoints):
        out = list(super().compute_constraint_params(path, gridpoints))
        out[-1][:, 1] = np.minimum(out[-1][:, 1], self._x_max)
        return tuple(out)


@dataclass
class DrakeToppraParametrizer:
    """Drake's Toppra (pydrake.multibody.optimization) on the same path."""
    plant: object
    name: str = "drake_toppra"
    # Samples of s(t) the output spline interpolates (C2 cubic through them).
    output_samples: int = 160

    def parametrize(self, path, velocity_limit, acceleration_limit):
        v = np.asarray(velocity_limit, float)
        a = np.asarray(acceleration_limit, float)
        if isinstance(path, HermiteSpline):      # the planner's paths; Drake's needs its own
            path = path.to_piecewise_polynomial()
        grid = Toppra.CalcGridPoints(path, CalcGridPointsOptions())
        solver = Toppra(path, self.plant, grid)
        solver.AddJointVelocityLimit(-v, v)
        solver.AddJointAccelerationLimit(-a, a)
        s_of_t = solver.SolvePathParameterization()
        if s_of_t is None:
            raise InfeasibleTimingError(
                f"Drake Toppra found no time parametrisation under velocity limits "
                f"{np.round(v, 3).tolist()} rad/s and acceleration limits "
                f"{np.round(a, 3).tolist()} rad/s^2")
        T = s_of_t.end_time()
        t = np.linspace(0.0, T, self.output_samples)
        s = np.clip([s_of_t.value(ti)[0, 0] for ti in t], 0.0, path.end_time())
        q = np.array([path.value(si).ravel() for si in s])
        return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
            t, q.T, np.zeros(q.shape[1]), np.zeros(q.shape[1]))
