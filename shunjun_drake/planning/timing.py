"""The swing's joint-space path and its time parametrisation under the servos' limits.

* `make_path` -- a smooth geometric path through postures (shape-preserving
  cubic in a path parameter s, so a joint that reverses at a waypoint stops
  there while the others pass through it without stopping, and no joint
  overshoots a waypoint).
* `TimeParametrizer` -- our interface; `ToppraParametrizer` (the `toppra`
  package, the default: the path itself with its exact derivatives, JointVelocityConstraint,
  JointAccelerationConstraint, TOPPRA) and `DrakeToppraParametrizer`
  (pydrake.multibody.optimization.Toppra) implement it.
* `swing_path` -- the geometry the planner hands toppra: "through" (the cubic
  above) or "synchronized" (`swing_trajectory` read as a path q(s)).
* `swing_trajectory` -- the exact reference timing: each segment between postures
  takes exactly the slowest joint's rest-to-rest bang-bang time, and every
  joint runs a trapezoidal (bang-coast-bang) profile at full acceleration
  that arrives at the same instant. Piecewise quadratic and exact, so the
  dense check never has to stretch it, and the time to the strike posture
  equals the rest-to-rest bound by construction.
* `certify` -- dense resampling of a timed PiecewisePolynomial against every
  position, velocity and acceleration limit; stretches time (never the path)
  until it passes, and refuses what it cannot fix.
* `check_collisions` -- conservative advancement along the path in a
  collision-filtered planning context.
* `bangbang_time` -- the rest-to-rest per-joint lower bound.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.errors import JointLimitError, UnreachableTargetError
from shunjun_drake.robot import JOINT_NAMES

log = logging.getLogger(__name__)


class InfeasibleTimingError(UnreachableTargetError):
    """The limits admit no trajectory along the path (or the path breaks a limit)."""


class PathCollisionError(UnreachableTargetError):
    """The swing would touch something other than the intended target."""


def bangbang_time(dq, v, a) -> np.ndarray:
    """Per-joint minimum rest-to-rest time for displacements dq under |qd|<=v, |qdd|<=a [s]."""
    dq, v, a = np.abs(np.asarray(dq, float)), np.asarray(v, float), np.asarray(a, float)
    tri = dq < v * v / a
    return np.where(tri, 2 * np.sqrt(dq / a), dq / v + v / a)


def rest_to_rest_bound(postures, v, a) -> float:
    """Sum over segments of the slowest joint's bang-bang time, stopping at each posture [s]."""
    postures = np.asarray(postures, float)
    return float(sum(bangbang_time(q1 - q0, v, a).max()
                     for q0, q1 in zip(postures[:-1], postures[1:])))


def make_path(postures, v, a) -> PiecewisePolynomial:
    """A shape-preserving cubic through postures (rows), parametrised by s in [0, 1].

    Knots are spaced by each segment's bang-bang time, so the path's speed
    in s is about even in time.
    """
    postures = np.asarray(postures, float)
    if len(postures) < 2:
        raise ValueError("a path needs at least two postures")
    seg = np.array([max(bangbang_time(q1 - q0, v, a).max(), 1e-3)
                    for q0, q1 in zip(postures[:-1], postures[1:])])
    s = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
    if len(postures) == 2:
        return PiecewisePolynomial.FirstOrderHold(s, postures.T)
    return PiecewisePolynomial.CubicShapePreserving(s, postures.T, zero_end_point_derivatives=False)


def _trapezoid(dq: float, T: float, v: float, a: float):
    """Cruise speed and ramp time of a full-acceleration trapezoid covering dq in T [s]."""
    dq = abs(dq)
    if dq <= 1e-12 or T <= 0.0:
        return 0.0, 0.0
    disc = max(a * a * T * T - 4.0 * a * dq, 0.0)
    vc = min((a * T - math.sqrt(disc)) / 2.0, v)
    return vc, vc / a


def _trapezoid_state(t, dq, T, vc, ta, a):
    """(q, qd) of the trapezoid at t in [0, T], starting at 0 (sign from dq)."""
    sgn = 1.0 if dq >= 0 else -1.0
    if vc == 0.0:
        return 0.0, 0.0
    if t <= ta:
        return sgn * 0.5 * a * t * t, sgn * a * t
    if t >= T - ta:
        r = max(T - t, 0.0)
        return dq - sgn * 0.5 * a * r * r, sgn * a * r
    return sgn * (0.5 * a * ta * ta + vc * (t - ta)), sgn * vc


def swing_trajectory(postures, v, a, *, straight_last: bool = True) -> PiecewisePolynomial:
    """Rest-to-rest through each posture (rows), each segment near its bang-bang time.

    In a free segment every joint accelerates at its limit, coasts at the speed
    that makes it arrive with the slowest joint, and brakes at its limit: the
    segment takes exactly max_j bangbang_time(dq_j). The last segment (onto
    the target) is, with `straight_last`, a straight line in joint space under
    one common trapezoid (the fastest the line allows), so the shinai comes in
    along the strike's own direction rather than sweeping through the target.
    Returns the exact piecewise quadratic as a PiecewisePolynomial (cubic
    Hermite on every switch time).
    """
    postures = np.asarray(postures, float)
    v, a = np.asarray(v, float), np.asarray(a, float)
    n = len(v)
    if len(postures) < 2:
        raise ValueError("a swing needs at least two postures")
    segments = [(q0, q1) for q0, q1 in zip(postures[:-1], postures[1:])
                if float(np.abs(q1 - q0).max()) > 1e-9]
    times, qs, qds = [0.0], [postures[0]], [np.zeros(n)]
    t0 = 0.0
    for k, (q0, q1) in enumerate(segments):
        dq = q1 - q0
        if straight_last and k == len(segments) - 1:
            moving = np.abs(dq) > 1e-12
            vs = float((v[moving] / np.abs(dq[moving])).min())
            as_ = float((a[moving] / np.abs(dq[moving])).min())
            T = float(bangbang_time(1.0, vs, as_))
            vc, ta = _trapezoid(1.0, T, vs, as_)
            prof = [(vc * abs(dq[j]), ta) for j in range(n)]
            acc = [as_ * abs(dq[j]) for j in range(n)]
        else:
            T = float(bangbang_time(dq, v, a).max())
            prof = [_trapezoid(dq[j], T, v[j], a[j]) for j in range(n)]
            acc = list(a)
        cuts = sorted({x for vc, ta in prof if vc > 0 for x in (ta, T - ta)} | {T})
        kept = []
        for c in cuts:
            if c > 1e-6 and (not kept or c - kept[-1] > 1e-6):
                kept.append(c)
        if T - kept[-1] > 1e-6:
            kept.append(T)
        kept[-1] = T
        for c in kept:
            st = [_trapezoid_state(c, dq[j], T, prof[j][0], prof[j][1], acc[j])
                  for j in range(n)]
            q = q0 + np.array([x[0] for x in st])
            qd = np.array([x[1] for x in st])
            if c == T:
                q, qd = q1.copy(), np.zeros(n)
            times.append(t0 + c)
            qs.append(q)
            qds.append(qd)
        t0 += T
    if len(times) < 2:
        times.append(1e-3)
        qs.append(postures[-1])
        qds.append(np.zeros(n))
    return PiecewisePolynomial.CubicHermite(np.array(times), np.array(qs).T, np.array(qds).T)


def swing_path(postures, v, a, *, geometry: str = "synchronized") -> PiecewisePolynomial:
    """The geometric path of a swing through postures (rows), to be time-parametrised.

    "synchronized": the exact per-segment bang-bang swing (`swing_trajectory`, the
    last segment straight) read as a path q(s), s in seconds, stopping at each
    posture: timed by toppra it reaches the rest-to-rest bound. "through": the
    shape-preserving cubic (`make_path`), on which joints that keep their direction
    pass the wind-up without stopping (and may beat the bound).
    """
    if geometry == "synchronized":
        return swing_trajectory(postures, v, a)
    if geometry == "through":
        return make_path(postures, v, a)
    raise ValueError(f"unknown path geometry {geometry!r}; valid: ['synchronized', 'through']")


# --------------------------------------------------------------------------
class HermiteSpline:
    """A piecewise cubic Hermite q(t) held as knot arrays, evaluated in numpy.

    The timed swing is exactly this (TOPP-RA's output, the bang-bang swing, time
    scalings and offsets of them), and its limits are checked exactly per piece,
    so the planner builds a Drake PiecewisePolynomial only once, for the output.
    Quacks like a PiecewisePolynomial where the planner needs it (value,
    vector_values, derivative(n).value, start/end_time, get_segment_times).
    """

    def __init__(self, breaks, q, qd):
        self.t = np.asarray(breaks, float)            # (N,)
        self.q = np.asarray(q, float)                 # (N, n)
        self.qd = np.asarray(qd, float)               # (N, n)
        h = np.diff(self.t)[:, None]
        p0, p1, m0, m1 = self.q[:-1], self.q[1:], self.qd[:-1], self.qd[1:]
        # q = c0 + c1 tau + c2 tau^2 + c3 tau^3 on each piece, tau = t - t_i.
        self._c = (p0, m0, (3 * (p1 - p0) / h - 2 * m0 - m1) / h,
                   (2 * (p0 - p1) / h + m0 + m1) / (h * h))
        self._h = h

    @classmethod
    def from_trajectory(cls, traj) -> "HermiteSpline":
        """A (C1, piecewise cubic) PiecewisePolynomial as knots; exact for such curves."""
        if isinstance(traj, cls):
            return traj
        b = np.asarray(traj.get_segment_times(), float)
        return cls(b, traj.vector_values(b).T, traj.derivative(1).vector_values(b).T)

    def to_piecewise_polynomial(self) -> PiecewisePolynomial:
        return PiecewisePolynomial.CubicHermite(self.t, self.q.T, self.qd.T)

    # --- PiecewisePolynomial-like access ------------------------------------
    def start_time(self) -> float:
        return float(self.t[0])

    def end_time(self) -> float:
        return float(self.t[-1])

    def get_segment_times(self):
        return list(self.t)

    def rows(self) -> int:
        return self.q.shape[1]

    def eval(self, ts, order: int = 0) -> np.ndarray:
        """(len(ts), n) values of the order-th derivative (0, 1, 2) at times ts."""
        if order not in (0, 1, 2):
            raise ValueError(f"derivative order {order} of a cubic; valid orders are 0, 1, 2")
        return self.eval_all(ts, orders=(order,))[0]

    def eval_all(self, ts, orders=(0, 1, 2)) -> list[np.ndarray]:
        """[(len(ts), n) values of each derivative in orders] at times ts, one lookup."""
        ts = np.clip(np.atleast_1d(np.asarray(ts, float)), self.t[0], self.t[-1])
        i = np.clip(np.searchsorted(self.t, ts, side="right") - 1, 0, len(self.t) - 2)
        tau = (ts - self.t[i])[:, None]
        c1, c2, c3 = (c[i] for c in self._c[1:])
        out = []
        for order in orders:
            if order == 0:
                out.append(self._c[0][i] + tau * (c1 + tau * (c2 + tau * c3)))
            elif order == 1:
                out.append(c1 + tau * (2 * c2 + 3 * tau * c3))
            else:
                out.append(2 * c2 + 6 * tau * c3)
        return out

    def vector_values(self, ts) -> np.ndarray:
        return self.eval(ts).T

    def value(self, t) -> np.ndarray:
        return self.eval([t]).T

    def derivative(self, order: int = 1) -> "_HermiteDerivative":
        return _HermiteDerivative(self, order)

    # --- transformations ------------------------------------------------------
    def offset(self, offsets) -> "HermiteSpline":
        return HermiteSpline(self.t, self.q + np.asarray(offsets, float), self.qd)

    def time_scaled(self, k: float) -> "HermiteSpline":
        return HermiteSpline(self.t[0] + (self.t - self.t[0]) * k, self.q, self.qd / k)

    # --- exact extremes -----------------------------------------------------------
    def extremes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Exact per-joint (min q, max q, max |qd|, max |qdd|) over the whole curve."""
        c0, c1, c2, c3 = self._c
        h = self._h
        acc = np.maximum(np.abs(2 * c2), np.abs(2 * c2 + 6 * c3 * h)).max(axis=0)
        vel = np.abs(self.qd).max(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            tv = np.where(np.abs(c3) > 1e-300, -c2 / (3 * c3), -1.0)     # qdd = 0
        inside = (tv > 0) & (tv < h)
        vv = np.where(inside, np.abs(c1 + tv * (2 * c2 + 3 * tv * c3)), 0.0)
        vel = np.maximum(vel, vv.max(axis=0))
        qmin, qmax = self.q.min(axis=0), self.q.max(axis=0)
        # Interior stationary points: roots of c1 + 2 c2 tau + 3 c3 tau^2.
        A, B, C = 3 * c3, 2 * c2, c1
        with np.errstate(divide="ignore", invalid="ignore"):
            disc = np.sqrt(np.maximum(B * B - 4 * A * C, 0.0))
            lin = np.where(np.abs(B) > 1e-300, -C / B, -1.0)
            quad = np.abs(A) > 1e-12 * (np.abs(B) + np.abs(C) + 1e-300)
            roots = [np.where(quad, (-B + disc) / (2 * A), lin),
                     np.where(quad, (-B - disc) / (2 * A), lin)]
        for r in roots:
            ok = (r > 0) & (r < h) & np.isfinite(r)
            r = np.where(ok, r, 0.0)
            val = c0 + r * (c1 + r * (c2 + r * c3))
            qmin = np.minimum(qmin, np.where(ok, val, np.inf).min(axis=0))
            qmax = np.maximum(qmax, np.where(ok, val, -np.inf).max(axis=0))
        return qmin, qmax, vel, acc


class _HermiteDerivative:
    def __init__(self, spline: HermiteSpline, order: int):
        self._s, self._k = spline, order

    def value(self, t) -> np.ndarray:
        return self._s.eval([t], self._k).T

    def vector_values(self, ts) -> np.ndarray:
        return self._s.eval(ts, self._k).T


class TimeParametrizer(Protocol):
    """Time-parametrise a geometric path q(s), s in [0, 1], from rest to rest."""
    name: str

    def parametrize(self, path: PiecewisePolynomial, velocity_limit: np.ndarray,
                    acceleration_limit: np.ndarray) -> PiecewisePolynomial:
        ...


class _DrakeGeometricPath:
    """A Drake PiecewisePolynomial q(s) as a toppra geometric path (exact derivatives)."""

    def __init__(self, path: PiecewisePolynomial):
        self._d = [path, path.derivative(1), path.derivative(2)]
        self._interval = np.array([path.start_time(), path.end_time()])
        self._dof = path.rows()

    def __call__(self, ss, order: int = 0):
        scalar = np.ndim(ss) == 0
        vals = self._d[order].vector_values(np.atleast_1d(np.asarray(ss, float))).T
        return vals[0] if scalar else vals

    @property
    def dof(self) -> int:
        return self._dof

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


def _gridpoints(path: PiecewisePolynomial, count: int, near_break: float = 0.15) -> np.ndarray:
    """count uniform points over the path, plus every break of it (where q'' jumps) and a
    point near_break of the uniform spacing either side of each break: TOPP-RA's
    interpolated constraints hold one path acceleration over each step, so the steps
    next to a kink of the path are kept short (the swing loses ~1 % there, not ~5 %)."""
    b = np.asarray(path.get_segment_times())
    h = (b[-1] - b[0]) / max(count - 1, 1)
    extra = np.concatenate([b - near_break * h, b + near_break * h])
    extra = extra[(extra > b[0]) & (extra < b[-1])]
    g = np.unique(np.concatenate([np.linspace(b[0], b[-1], count), b, extra]))
    # Drop points closer than 1e-6 of the interval (toppra divides by the spacing).
    keep = np.concatenate([[True], np.diff(g) > 1e-6 * (b[-1] - b[0])])
    g = g[keep]
    g[-1] = b[-1]
    return g


def timed_from_parameters(path: PiecewisePolynomial, grid, sd) -> "HermiteSpline":
    """q(t) from a path q(s) and the path speed sd at gridpoints, constant s-acceleration
    between them (TOPP-RA's own parametrisation), as a cubic Hermite spline (a
    HermiteSpline) on the gridpoints and the midpoints between them: positions and
    velocities exact there."""
    grid, sd = np.asarray(grid, float), np.maximum(np.asarray(sd, float), 0.0)
    x = sd * sd
    ds = np.diff(grid)
    xm = 0.5 * (x[:-1] + x[1:])                       # x = sd^2 is linear in s
    sdm = np.sqrt(xm)
    t_half1 = ds / np.maximum(sd[:-1] + sdm, 1e-12)    # 2 (ds/2) / (sd_i + sd_m)
    t_half2 = ds / np.maximum(sdm + sd[1:], 1e-12)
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
        import toppra.constraint as constraint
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

    def parametrize(self, path, velocity_limit, acceleration_limit):
        import toppra.algorithm as algo
        v = np.asarray(velocity_limit, float)
        a = np.asarray(acceleration_limit, float)
        cons = _toppra_constraints(tuple(v.tolist()), tuple(a.tolist()))
        grid = _gridpoints(path, self.gridpoints)
        instance = algo.TOPPRA(cons, _DrakeGeometricPath(path), gridpoints=grid)
        _, sd, _ = instance.compute_parameterization(0.0, 0.0)
        if sd is None or not np.all(np.isfinite(sd)):
            raise InfeasibleTimingError(
                f"toppra found no time parametrisation of the swing under velocity limits "
                f"{np.round(v, 3).tolist()} rad/s and acceleration limits "
                f"{np.round(a, 3).tolist()} rad/s^2 (joints {list(JOINT_NAMES)}); raise the "
                f"limits in the robot YAML or choose other waypoints")
        return timed_from_parameters(path, grid, sd)


@dataclass
class DrakeToppraParametrizer:
    """Drake's Toppra (pydrake.multibody.optimization) on the same path."""
    plant: object
    name: str = "drake_toppra"
    output_samples: int = 160

    def parametrize(self, path, velocity_limit, acceleration_limit):
        from pydrake.multibody.optimization import CalcGridPointsOptions, Toppra
        v = np.asarray(velocity_limit, float)
        a = np.asarray(acceleration_limit, float)
        grid = Toppra.CalcGridPoints(path, CalcGridPointsOptions())
        toppra = Toppra(path, self.plant, grid)
        toppra.AddJointVelocityLimit(-v, v)
        toppra.AddJointAccelerationLimit(-a, a)
        s_of_t = toppra.SolvePathParameterization()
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


# --------------------------------------------------------------------------
@dataclass
class LimitReport:
    """Worst use of each limit over a dense resampling (1.0 = at the limit)."""
    max_velocity_ratio: float
    max_acceleration_ratio: float
    position_margin_rad: float
    samples: int
    time_scale: float = 1.0


def _times(traj, dt_s, with_breaks: bool = False):
    n = max(2, int(math.ceil((traj.end_time() - traj.start_time()) / dt_s)) + 1)
    t = np.linspace(traj.start_time(), traj.end_time(), n)
    if with_breaks:
        # A piecewise cubic's acceleration is linear in each piece: its extremes
        # sit at the breaks, approached from either side.
        b = np.asarray(traj.get_segment_times())
        t = np.unique(np.concatenate([t, b, np.clip(b - 1e-9, b[0], b[-1]),
                                      np.clip(b + 1e-9, b[0], b[-1])]))
    return t


def limit_report(traj, lower, upper, v, a, dt_s: float = 1e-3, *,
                 dense: bool = True) -> LimitReport:
    """Worst use of every limit by traj (a HermiteSpline or a C1 piecewise-cubic
    PiecewisePolynomial): exact per piece (a cubic's extremes), and, with `dense`, on
    a resampling every dt_s (plus both sides of every break) as a cross-check."""
    spline = HermiteSpline.from_trajectory(traj)
    qmin, qmax, vmax, amax = spline.extremes()
    t = np.zeros(0)
    if dense:
        t = _times(spline, dt_s, with_breaks=True)
        q, qd, qdd = spline.eval_all(t)
        qmin, qmax = np.minimum(qmin, q.min(axis=0)), np.maximum(qmax, q.max(axis=0))
        vmax = np.maximum(vmax, np.abs(qd).max(axis=0))
        amax = np.maximum(amax, np.abs(qdd).max(axis=0))
    margin = float(min((qmin - np.asarray(lower)).min(), (np.asarray(upper) - qmax).min()))
    return LimitReport(float((vmax / v).max()), float((amax / a).max()), margin, len(t))


def time_scaled(traj: PiecewisePolynomial, k: float) -> PiecewisePolynomial:
    """The same path k times slower (velocity / k, acceleration / k^2)."""
    breaks = np.asarray(traj.get_segment_times())
    d1 = traj.derivative(1)
    q = np.array([traj.value(b).ravel() for b in breaks])
    qd = np.array([d1.value(b).ravel() for b in breaks]) / k
    return PiecewisePolynomial.CubicHermite(breaks[0] + (breaks - breaks[0]) * k, q.T, qd.T)


def certify(traj, lower, upper, v, a, *, dt_s: float = 1e-3,
            max_stretch: float = 1.5) -> tuple["HermiteSpline", LimitReport]:
    """Check traj (exactly per piece and densely) against every limit; stretch time
    until it passes, or raise. Returns the (stretched) swing as a HermiteSpline."""
    v, a = np.asarray(v, float), np.asarray(a, float)
    traj = HermiteSpline.from_trajectory(traj)
    scale = 1.0
    for _ in range(4):
        # The exact per-piece extremes find the stretch; the dense resampling
        # cross-checks the one that passes.
        rep = limit_report(traj, lower, upper, v, a, dt_s, dense=False)
        k = max(rep.max_velocity_ratio, math.sqrt(rep.max_acceleration_ratio))
        if k <= 1.0:
            rep = limit_report(traj, lower, upper, v, a, dt_s)
            k = max(rep.max_velocity_ratio, math.sqrt(rep.max_acceleration_ratio))
        if rep.position_margin_rad < -1e-6:
            raise JointLimitError(f"the swing leaves the joint limits by "
                                  f"{-rep.position_margin_rad:.4f} rad; refused")
        if k <= 1.0:
            rep.time_scale = scale
            return traj, rep
        k *= 1.002
        scale *= k
        if scale > max_stretch:
            break
        traj = traj.time_scaled(k)
    raise InfeasibleTimingError(f"the timed swing exceeds its limits (velocity x"
                                f"{rep.max_velocity_ratio:.3f}, acceleration x"
                                f"{rep.max_acceleration_ratio:.3f}) even stretched {scale:.2f}x")


class _BodyMotion:
    """How far any point of each arm geometry moves from sample i on [m] (in A, or
    relative to a lower arm body), from the package's vectorised forward kinematics at every
    sample (true angles q, N x 5).

    Between two samples a rigid motion moves a point x by an affine function of x,
    so no point of a geometry moves farther than the farthest corner of its bounding
    box (`kernels.corner_steps`). Summed over the samples from i to m,
    plus the largest one-sample step (the motion between two samples), that bounds
    the swept motion; the sums are cumulative, so where a budget runs out is one
    comparison of every later sample against a threshold.
    """

    def __init__(self, st: np.ndarray):
        """st[m, f]: bound on entry f's motion from sample m to m + 1 [m], (N-1, F)."""
        n, num = len(st) + 1, st.shape[1]
        # arc[m, f]: the bound summed from sample 0 to m (the motion from i to m is at
        # most arc[m] - arc[i]); plus the largest one-sample step, for the motion
        # between samples.
        self._arc = np.concatenate([np.zeros((1, num)), np.cumsum(st, axis=0)])
        self._slack = st.max(axis=0) if len(st) else np.zeros(num)
        self.n = n

    @classmethod
    def of_arm(cls, model, q: np.ndarray, self_pairs) -> "_BodyMotion":
        """One entry per arm geometry (the motion in A of its bounding box: the bound
        for obstacle pairs), then one per (a, g) in self_pairs, arm body a below the
        body of geometry g (the motion of g's bounding box in body a's frame: the
        bound for the arm's own pairs, a geometry of body a against g). Each step is
        the farthest any corner of the box moves (a point's motion is affine in the
        point, so its length is largest at a corner)."""
        from shunjun_drake.kinematics import forward_kinematics
        from shunjun_drake.planning.kernels import corner_steps
        p, R = forward_kinematics(q, model.robot.link_lengths_m)
        body = np.asarray(model.geometry_spheres()[1], dtype=np.int64)
        a = np.array([k for k, _ in self_pairs], dtype=np.int64)
        g = np.array([k for _, k in self_pairs], dtype=np.int64)
        motion = cls(corner_steps(p, R, body, model.geometry_corners(), a, g))
        motion.p, motion.R = p, R          # the samples' kinematics, for the lower bounds
        return motion

    def first_exceeding(self, i: int, limits: np.ndarray) -> int:
        """The first sample m > i where some entry f's bound from i exceeds limits[f]
        (entries with an infinite limit never do)."""
        if i + 1 >= self.n:
            return self.n
        arc = self._arc
        threshold = arc[i] + (limits - self._slack)
        # arc is non-decreasing down each column: the first row past any threshold,
        # looked for in windows (a budget mostly lasts tens of samples).
        lo, width = i + 1, 64
        while lo < self.n:
            hi = min(lo + width, self.n)
            over = (arc[lo:hi] > threshold).any(axis=1)
            k = int(over.argmax())
            if over[k]:
                return lo + k
            lo, width = hi, 4 * width
        return self.n


class _PathPairs:
    """Every pair of geometries the path check watches in one collision-filtered
    context -- each arm geometry against each static obstacle it may not touch, and
    the arm's own unfiltered pairs -- with its motion entry and a cheap lower bound on
    its distance at a posture: the arm geometry's bounding sphere against the
    obstacle's bounding box, or sphere against sphere (`kernels.pair_lower_bounds`).

    This is the check's broad phase: a pair whose bound is beyond the cap needs no
    SceneGraph query, the rest get one each (ComputeSignedDistancePairClosestPoints).
    """

    def __init__(self, model, target, self_keys):
        from shunjun_drake.planning.model import box_half_extents
        index, body, centre, radius = model.geometry_spheres()
        G = len(index)
        row = {k: i for i, k in enumerate(self_keys)}
        self._body = np.asarray(body, dtype=np.int64)
        self._centre, self._radius = np.asarray(centre, float), np.asarray(radius, float)
        ctx = model.plant_context(target)
        model.plant.SetPositions(ctx, 0.5 * (model.lower_true + model.upper_true))
        query = model.plant.get_geometry_query_input_port().Eval(ctx)
        inspector = query.inspector()
        arm = sorted(index, key=index.get)
        others = [g for g in model.geometry_names if g not in index]
        X_AW = model.X_WA.inverse()
        R_list, c_list, h_list = [], [], []
        for gid in others:
            half = box_half_extents(inspector.GetShape(gid))
            if half is None:           # a shape without a box: always queried
                half = np.full(3, np.inf)
            X = X_AW @ query.GetPoseInWorld(gid)
            R_list.append(X.rotation().matrix())
            c_list.append(X.translation())
            h_list.append(half)
        self._R_AH = np.array(R_list).reshape(-1, 3, 3)
        self._c_H = np.array(c_list).reshape(-1, 3)
        self._half = np.array(h_list).reshape(-1, 3)
        ids, cols, wg, wh, sa, sb = [], [], [], [], [], []
        safe = model.never_near_pairs()
        for g, ga in enumerate(arm):
            for h, gh in enumerate(others):
                if (not inspector.CollisionFiltered(ga, gh) and (ga, gh) not in safe
                        and (gh, ga) not in safe):
                    ids.append((ga, gh))
                    cols.append(g)
                    wg.append(g)
                    wh.append(h)
        for g, ga in enumerate(arm):
            for h in range(g + 1, G):
                if inspector.CollisionFiltered(ga, arm[h]):
                    continue
                lo, hi = (g, h) if body[g] <= body[h] else (h, g)
                if body[lo] == body[hi]:   # fixed to each other: any bound holds
                    col = lo
                else:                      # the higher body's geometry in the lower's frame
                    key = (int(body[lo]), hi)
                    if key not in row:
                        raise _UnlistedPair
                    col = G + row[key]
                ids.append((arm[lo], arm[hi]))
                cols.append(col)
                sa.append(lo)
                sb.append(hi)
        self.ids = ids
        self.cols = np.array(cols, dtype=np.int64)
        self._wg, self._wh = np.array(wg, dtype=np.int64), np.array(wh, dtype=np.int64)
        self._sa, self._sb = np.array(sa, dtype=np.int64), np.array(sb, dtype=np.int64)

    def lower_bounds(self, p: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Each pair's distance lower bound [m] (in the order of `ids`) at a sample with
        kinematics p (6, 3), R (6, 3, 3); a positive bound holds, a pair that overlaps
        gets one <= 0."""
        from shunjun_drake.planning.kernels import pair_lower_bounds
        return pair_lower_bounds(p, R, self._body, self._centre, self._radius, self._R_AH,
                                 self._c_H, self._half, self._wg, self._wh, self._sa, self._sb)


def path_pairs(model, target, self_keys) -> _PathPairs:
    """The path check's pairs for target's context, built once and kept with the model."""
    key = (target, tuple(self_keys))
    if key not in model._path_pairs:
        model._path_pairs[key] = _PathPairs(model, target, self_keys)
    return model._path_pairs[key]


class _UnlistedPair(Exception):
    """A pair of the arm's own geometries not in model.arm_self_entries() came up."""


def check_collisions(model, traj, target: str | None, *, clearance_m: float = 0.001,
                     dt_s: float = 1e-3, cap_m: float = 0.05, fine_m: float = 0.025):
    """Conservative advancement along traj (true angles); see `_check_collisions`."""
    kw = dict(clearance_m=clearance_m, dt_s=dt_s, cap_m=cap_m, fine_m=fine_m)
    try:
        return _check_collisions(model, traj, target, **kw)
    except _UnlistedPair:
        return _check_collisions(model, traj, target, all_self_pairs=True, **kw)


def _check_collisions(model, traj, target: str | None, *, clearance_m: float = 0.001,
                      dt_s: float = 1e-3, cap_m: float = 0.05, fine_m: float = 0.025,
                      all_self_pairs: bool = False):
    """Conservative advancement along traj (true angles) in target's filtered context.

    Two bodies d apart cannot touch while their relative motion moves no point
    more than d - clearance. That motion is bounded from the forward kinematics at
    every dense sample (`_BodyMotion`): for an obstacle against an arm geometry, how
    far the farthest corner of its bounding box has moved in A since the query;
    between a geometry of arm body a and one of a higher body b, how far the
    latter's corners have moved in a's frame. So each distance query certifies the
    path up to the first sample where some pair's bound is used up, and the next
    query goes there.

    Coarse then fine: a full query looks at every watched pair (`_PathPairs`:
    unfiltered, and not proven apart over the joint limits): those whose
    bounding-volume distance is beyond cap_m count as that far, the others get a
    SceneGraph distance each. It certifies the pairs farther than fine_m for as long
    as their budget from that sample lasts; meanwhile only the pairs nearer than
    fine_m are re-queried, with their own, shorter budgets. When the far budget
    runs out, the next query is a full one again.
    Returns (queries, closest distance, pair names); raises PathCollisionError.
    """
    t = _times(traj, dt_s)
    q = traj.vector_values(t).T
    geometry, body = model.geometry_spheres()[:2]
    num_geometries = len(geometry)
    # The arm's own pairs the filter lets through; every one, should another turn up.
    self_keys = (model.arm_self_entries() if not all_self_pairs else
                 [(k, g) for g in range(num_geometries) for k in range(body[g])])
    motion = _BodyMotion.of_arm(model, q, self_keys)
    num_entries = num_geometries + len(self_keys)
    ctx = model.plant_context(target)
    plant = model.plant
    port = plant.get_geometry_query_input_port()
    state = dict(closest=cap_m, ids=None)
    pairs_watched = path_pairs(model, target, self_keys)
    ids, cols = pairs_watched.ids, pairs_watched.cols
    n = len(t)

    def full_query(i):
        """([(d, entry, ids)] of every pair whose lower bound is within cap_m, queried at
        sample i; the entries' limits from the others' lower bounds, all >= cap_m)."""
        lb = pairs_watched.lower_bounds(motion.p[i], motion.R[i])
        near = lb < cap_m
        limits = np.full(num_entries, np.inf)
        np.minimum.at(limits, cols[~near], lb[~near])
        plant.SetPositions(ctx, q[i])
        query = port.Eval(ctx)
        out = [(query.ComputeSignedDistancePairClosestPoints(*ids[k]).distance, int(cols[k]),
                ids[k]) for k in np.flatnonzero(near)]
        return out, limits - clearance_m

    def budget(pairs, i, limits):
        """Fold pairs [(d, entry, ids)] at sample i into the entries' limits."""
        for d, c, ids in pairs:
            if d < state["closest"]:
                state["closest"], state["ids"] = d, ids
            if d < clearance_m:
                a, b = model.pair_names(ids)
                raise PathCollisionError(
                    f"the swing brings {a} within {d * 1e3:.1f} mm of {b} at "
                    f"t = {t[i]:.3f} s (clearance {clearance_m * 1e3:.1f} mm); refused")
            if d - clearance_m < limits[c]:
                limits[c] = d - clearance_m

    i, queries = 0, 0
    while True:
        # Full query at i: the far pairs' budget runs from here to j_far.
        pairs, limits = full_query(i)
        queries += 1
        near = [p for p in pairs if p[0] < fine_m]
        budget([p for p in pairs if p[0] >= fine_m], i, limits)
        j_far = motion.first_exceeding(i, limits)
        while True:
            j = j_far
            if near:
                limits = np.full(num_entries, np.inf)
                budget(near, i, limits)
                j = min(j, motion.first_exceeding(i, limits))
            if i == n - 1:
                return queries, state["closest"], (model.pair_names(state["ids"])
                                                   if state["ids"] else None)
            i = min(max(j - 1, i + 1), n - 1)
            if i >= j_far - 1 or not near:
                break
            # Fine query: only the near pairs, each on its own.
            plant.SetPositions(ctx, q[i])
            query = port.Eval(ctx)
            near = [(query.ComputeSignedDistancePairClosestPoints(*ids).distance, c, ids)
                    for _, c, ids in near]
            queries += 1
