"""The swing's joint-space path and its time parametrisation under the servos' limits.

* `make_path` -- a smooth geometric path through postures (shape-preserving
  cubic in a path parameter s, so a joint that reverses at a waypoint stops
  there while the others pass through it without stopping, and no joint
  overshoots a waypoint).
* `TimeParametrizer` -- our interface; `ToppraParametrizer` (the `toppra`
  package: SplineInterpolator, JointVelocityConstraint,
  JointAccelerationConstraint, TOPPRA) and `DrakeToppraParametrizer`
  (pydrake.multibody.optimization.Toppra) implement it.
* `swing_trajectory` -- the planner's own timing: each segment between postures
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

from ..errors import JointLimitError, UnreachableTargetError
from ..robot import JOINT_NAMES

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


class TimeParametrizer(Protocol):
    """Time-parametrise a geometric path q(s), s in [0, 1], from rest to rest."""
    name: str

    def parametrize(self, path: PiecewisePolynomial, velocity_limit: np.ndarray,
                    acceleration_limit: np.ndarray) -> PiecewisePolynomial:
        ...


def _path_samples(path: PiecewisePolynomial, per_segment: int) -> np.ndarray:
    breaks = np.asarray(path.get_segment_times())
    ss = [np.linspace(b0, b1, per_segment, endpoint=False) for b0, b1 in zip(breaks[:-1], breaks[1:])]
    return np.concatenate(ss + [[breaks[-1]]])


@dataclass
class ToppraParametrizer:
    """TOPP-RA from the `toppra` package on a cubic spline through samples of the path."""
    name: str = "toppra"
    # Path samples per segment given to toppra's SplineInterpolator.
    samples_per_segment: int = 12
    # Grid points of the TOPP-RA problem.
    gridpoints: int = 120
    # Resampled times of the output Hermite spline.
    output_samples: int = 160

    def parametrize(self, path, velocity_limit, acceleration_limit):
        import toppra as ta
        import toppra.algorithm as algo
        import toppra.constraint as constraint
        ss = _path_samples(path, self.samples_per_segment)
        qs = np.array([path.value(s).ravel() for s in ss])
        spline = ta.SplineInterpolator(ss, qs)
        v = np.asarray(velocity_limit, float)
        a = np.asarray(acceleration_limit, float)
        cons = [constraint.JointVelocityConstraint(np.stack([-v, v], axis=1)),
                constraint.JointAccelerationConstraint(np.stack([-a, a], axis=1))]
        grid = np.unique(np.concatenate([np.linspace(0, ss[-1], self.gridpoints),
                                         np.asarray(path.get_segment_times())]))
        instance = algo.TOPPRA(cons, spline, gridpoints=grid, parametrizer="ParametrizeConstAccel")
        traj = instance.compute_trajectory(0.0, 0.0)
        if traj is None:
            raise InfeasibleTimingError(
                f"toppra found no time parametrisation of the swing under velocity limits "
                f"{np.round(v, 3).tolist()} rad/s and acceleration limits "
                f"{np.round(a, 3).tolist()} rad/s^2 (joints {list(JOINT_NAMES)}); raise the "
                f"limits in the robot YAML or choose other waypoints")
        T = float(traj.duration)
        t = np.linspace(0.0, T, self.output_samples)
        q = traj(t)
        return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
            t, q.T, np.zeros(q.shape[1]), np.zeros(q.shape[1]))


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
        sd = np.array([s_of_t.EvalDerivative(ti, 1)[0, 0] for ti in t])
        dpath = path.derivative(1)
        q = np.array([path.value(si).ravel() for si in s])
        qd = np.array([dpath.value(si).ravel() * sdi for si, sdi in zip(s, sd)])
        del qd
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


def limit_report(traj: PiecewisePolynomial, lower, upper, v, a, dt_s: float = 1e-3) -> LimitReport:
    t = _times(traj, dt_s, with_breaks=True)
    q = traj.vector_values(t).T
    qd = traj.derivative(1).vector_values(t).T
    qdd = traj.derivative(2).vector_values(t).T
    margin = float(min((q - np.asarray(lower)).min(), (np.asarray(upper) - q).min()))
    return LimitReport(float((np.abs(qd) / v).max()), float((np.abs(qdd) / a).max()), margin,
                       len(t))


def time_scaled(traj: PiecewisePolynomial, k: float) -> PiecewisePolynomial:
    """The same path k times slower (velocity / k, acceleration / k^2)."""
    breaks = np.asarray(traj.get_segment_times())
    d1 = traj.derivative(1)
    q = np.array([traj.value(b).ravel() for b in breaks])
    qd = np.array([d1.value(b).ravel() for b in breaks]) / k
    return PiecewisePolynomial.CubicHermite(breaks[0] + (breaks - breaks[0]) * k, q.T, qd.T)


def certify(traj: PiecewisePolynomial, lower, upper, v, a, *, dt_s: float = 1e-3,
            max_stretch: float = 1.5) -> tuple[PiecewisePolynomial, LimitReport]:
    """Check traj densely against every limit; stretch time until it passes, or raise."""
    v, a = np.asarray(v, float), np.asarray(a, float)
    scale = 1.0
    for _ in range(4):
        rep = limit_report(traj, lower, upper, v, a, dt_s)
        if rep.position_margin_rad < -1e-6:
            raise JointLimitError(f"the swing leaves the joint limits by "
                                  f"{-rep.position_margin_rad:.4f} rad; refused")
        k = max(rep.max_velocity_ratio, math.sqrt(rep.max_acceleration_ratio))
        if k <= 1.0:
            rep.time_scale = scale
            return traj, rep
        k *= 1.002
        scale *= k
        if scale > max_stretch:
            break
        traj = time_scaled(traj, k)
    raise InfeasibleTimingError(f"the timed swing exceeds its limits (velocity x"
                                f"{rep.max_velocity_ratio:.3f}, acceleration x"
                                f"{rep.max_acceleration_ratio:.3f}) even stretched {scale:.2f}x")


def reach_radii(robot) -> np.ndarray:
    """radius[j, k]: bound on the distance from joint j's axis to any point of arm body k
    (the links from j to k, plus the servo boxes and tsuba off the link axis) [m]."""
    L = robot.link_lengths_m
    pad = 0.04  # servo boxes and the tsuba stick out of the link axis
    r = np.zeros((5, 5))
    for j in range(5):
        for k in range(j, 5):
            r[j, k] = L[j:k + 1].sum() + pad
    return r


def _advancement_rows(radii):
    """Pair family -> per-joint motion weights: an obstacle vs arm body k moves with
    joints 0..k, arm bodies k < k2 relative to each other with joints k+1..k2."""
    keys, rows = [], []
    for k in range(5):
        m = np.zeros(5)
        m[:k + 1] = radii[:k + 1, k]
        keys.append((None, k))
        rows.append(m)
        for k2 in range(k + 1, 5):
            m = np.zeros(5)
            m[k + 1:k2 + 1] = radii[k + 1:k2 + 1, k2]
            keys.append((k, k2))
            rows.append(m)
    return keys, np.array(rows)


def check_collisions(model, traj: PiecewisePolynomial, target: str | None, *,
                     clearance_m: float = 0.001, dt_s: float = 1e-3, cap_m: float = 0.08):
    """Conservative advancement along traj (true angles) in target's filtered context.

    Two bodies d apart cannot touch while their relative motion moves no point
    more than d - clearance; that motion is bounded by sum_j |dq_j| rho_j over
    the joints between them (all joints up to the arm body for an obstacle).
    So each distance query certifies the path up to the first sample where
    some pair's bound is used up, and the next query goes there: far from
    everything the steps are long (pairs beyond cap_m count as cap_m away),
    near an obstacle they shrink. Returns (queries, closest distance, pair
    names); raises PathCollisionError.
    """
    keys, weights = _advancement_rows(reach_radii(model.robot))
    t = _times(traj, dt_s)
    q = traj.vector_values(t).T
    dq = np.abs(np.diff(q, axis=0))
    # travelled[p, i]: motion bound of pair family p from sample 0 to sample i [m].
    travelled = np.concatenate([np.zeros((len(keys), 1)), np.cumsum(dq @ weights.T, axis=0).T],
                               axis=1)
    row = {k: i for i, k in enumerate(keys)}
    # Pairs beyond cap_m are bounded by the fastest-moving family.
    full = travelled.max(axis=0)
    i, queries, closest, closest_ids = 0, 0, cap_m, None
    n = len(t)
    while True:
        nearest = {}
        for d, key, ids in model.close_pairs(q[i], target, cap_m):
            if d < nearest.get(key, (cap_m,))[0]:
                nearest[key] = (d, ids)
        queries += 1
        j = int(np.searchsorted(full, full[i] + cap_m - clearance_m, side="right"))
        for key, (d, ids) in nearest.items():
            if d < closest:
                closest, closest_ids = d, ids
            if d < clearance_m:
                a, b = model.pair_names(ids)
                raise PathCollisionError(
                    f"the swing brings {a} within {d * 1e3:.1f} mm of {b} at "
                    f"t = {t[i]:.3f} s (clearance {clearance_m * 1e3:.1f} mm); refused")
            tr = travelled[row[key]]
            j = min(j, int(np.searchsorted(tr, tr[i] + d - clearance_m, side="right")))
        if i == n - 1:
            break
        i = min(max(j - 1, i + 1), n - 1)
    return queries, closest, (model.pair_names(closest_ids) if closest_ids else None)
