"""The swing's joint-space path through its postures, and the bang-bang bounds on its time.

* `bangbang_time`, `rest_to_rest_bound` -- the rest-to-rest per-joint lower bound.
* `make_path` -- a smooth geometric path through postures (shape-preserving
  cubic in a path parameter s, so a joint that reverses at a waypoint stops
  there while the others pass through it without stopping, and no joint
  overshoots a waypoint).
* `swing_trajectory` -- the exact reference timing: each segment between postures
  takes exactly the slowest joint's rest-to-rest bang-bang time, and every
  joint runs a trapezoidal (bang-coast-bang) profile at full acceleration
  that arrives at the same instant. Piecewise quadratic and exact, so the
  dense check never has to stretch it, and the time to the strike posture
  equals the rest-to-rest bound by construction.
* `straight_time_at` -- when a straight segment of it is a given fraction of the way.
* `overlapped_swing` -- `swing_trajectory`'s segments, each started before the one
  before it ends (a fraction of the shorter of the two): the joints blend through
  the wind-up instead of stopping there (the last segment's straight end, onto the
  target, is kept).
* `swing_path` -- the geometry the planner hands the time parametriser: "through"
  (the cubic above), "synchronized" (`swing_trajectory` read as a path q(s)) or
  "overlap" (`overlapped_swing` read as a path).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.planning.spline import HermiteSpline

#: Shortest knot spacing of `make_path`: a segment whose postures (nearly) coincide
#: still gets this much bang-bang time, so the knots stay distinct [s].
MIN_SEGMENT_TIME_S = 1e-3
#: A joint displacement below this counts as none (no trapezoid to run) [rad].
ZERO_DISPLACEMENT_RAD = 1e-12
#: `swing_trajectory` skips a segment whose largest joint move is below this [rad].
MIN_SEGMENT_MOVE_RAD = 1e-9
#: Switch times of one segment closer than this are merged into one knot [s].
MIN_KNOT_SPACING_S = 1e-6
#: Length of the hold `swing_trajectory` returns when no posture moves [s].
EMPTY_SWING_S = 1e-3
#: `overlapped_swing` starts each segment this fraction of the shorter of it and the
#: one before it early.
OVERLAP_FRACTION = 0.5
#: The path geometries `swing_path` (and through.through_path) make.
GEOMETRIES = ("overlap", "through", "synchronized")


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
    seg = np.array([max(bangbang_time(q1 - q0, v, a).max(), MIN_SEGMENT_TIME_S)
                    for q0, q1 in zip(postures[:-1], postures[1:])])
    s = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
    if len(postures) == 2:
        return PiecewisePolynomial.FirstOrderHold(s, postures.T)
    return PiecewisePolynomial.CubicShapePreserving(s, postures.T, zero_end_point_derivatives=False)


def _trapezoid(dq: float, T: float, v: float, a: float):
    """Cruise speed and ramp time of a full-acceleration trapezoid covering dq in T [s]."""
    dq = abs(dq)
    if dq <= ZERO_DISPLACEMENT_RAD or T <= 0.0:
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


def _trapezoids(dq, T: float, v, a):
    """`_trapezoid` of each joint (arrays over the joints): (cruise speeds, ramp times)."""
    dq = np.abs(dq)
    moving = (dq > ZERO_DISPLACEMENT_RAD) & (T > 0.0)
    disc = np.maximum(a * a * T * T - 4.0 * a * dq, 0.0)
    vc = np.where(moving, np.minimum((a * T - np.sqrt(disc)) / 2.0, v), 0.0)
    return vc, np.where(moving, vc / a, 0.0)


def _trapezoid_states(t, dq, T: float, vc, ta, a):
    """`_trapezoid_state` of each joint (columns: arrays over the joints) at each of
    the times t (rows): (q, qd), each (len(t), joints)."""
    t = np.asarray(t, float)[:, None]
    sgn = np.where(dq >= 0, 1.0, -1.0)
    r = np.maximum(T - t, 0.0)
    ramp_up, ramp_down = t <= ta, t >= T - ta
    q = np.where(ramp_up, sgn * 0.5 * a * t * t,
                 np.where(ramp_down, dq - sgn * 0.5 * a * r * r,
                          sgn * (0.5 * a * ta * ta + vc * (t - ta))))
    qd = np.where(ramp_up, sgn * a * t, np.where(ramp_down, sgn * a * r, sgn * vc))
    still = vc == 0.0
    return np.where(still, 0.0, q), np.where(still, 0.0, qd)


def swing_trajectory(postures, v, a, *, straight_last: bool = True) -> PiecewisePolynomial:
    """Rest-to-rest through each posture (rows), each segment near its bang-bang time.

    In a free segment every joint accelerates at its limit, coasts at the speed
    that makes it arrive with the slowest joint, and brakes at its limit: the
    segment takes exactly max_j bangbang_time(dq_j). The last segment (onto
    the target) is, with `straight_last`, a straight line in joint space under
    one common trapezoid (the fastest the line allows), so the shinai comes in
    along the strike's own direction rather than sweeping through the target.
    Returns the exact piecewise quadratic as a PiecewisePolynomial (cubic
    Hermite on every switch time; `swing_spline`: the same knots as a HermiteSpline).
    """
    t, q, qd = _swing_knots(postures, v, a, straight_last=straight_last)
    return PiecewisePolynomial.CubicHermite(t, q.T, qd.T)


def swing_spline(postures, v, a, *, straight_last: bool = True) -> HermiteSpline:
    """`swing_trajectory`'s knots as a HermiteSpline (evaluated in numpy: the planner's
    internal paths)."""
    return HermiteSpline(*_swing_knots(postures, v, a, straight_last=straight_last))


def _swing_knots(postures, v, a, *, straight_last: bool = True):
    """(times, positions (rows), velocities (rows)) of `swing_trajectory`'s knots.

    In a free segment every joint accelerates at its limit, coasts at the speed
    that makes it arrive with the slowest joint, and brakes at its limit: the
    segment takes exactly max_j bangbang_time(dq_j). The last segment (onto
    the target) is, with `straight_last`, a straight line in joint space under
    one common trapezoid (the fastest the line allows), so the shinai comes in
    """
    postures = np.asarray(postures, float)
    v, a = np.asarray(v, float), np.asarray(a, float)
    n = len(v)
    if len(postures) < 2:
        raise ValueError("a swing needs at least two postures")
    segments = [(q0, q1) for q0, q1 in zip(postures[:-1], postures[1:])
                if float(np.abs(q1 - q0).max()) > MIN_SEGMENT_MOVE_RAD]
    times, qs, qds = [0.0], [postures[0]], [np.zeros(n)]
    t0 = 0.0
    for k, (q0, q1) in enumerate(segments):
        dq = q1 - q0
        if straight_last and k == len(segments) - 1:
            moving = np.abs(dq) > ZERO_DISPLACEMENT_RAD
            vs = float((v[moving] / np.abs(dq[moving])).min())
            as_ = float((a[moving] / np.abs(dq[moving])).min())
            T = float(bangbang_time(1.0, vs, as_))
            vc, ta = _trapezoid(1.0, T, vs, as_)
            vcs, tas = vc * np.abs(dq), np.full(n, ta)
            acc = as_ * np.abs(dq)
        else:
            T = float(bangbang_time(dq, v, a).max())
            vcs, tas = _trapezoids(dq, T, v, a)
            acc = a
        cuts = sorted({float(x) for vc, ta in zip(vcs, tas) if vc > 0 for x in (ta, T - ta)}
                      | {T})
        kept = []
        for c in cuts:
            if c > MIN_KNOT_SPACING_S and (not kept or c - kept[-1] > MIN_KNOT_SPACING_S):
                kept.append(c)
        if T - kept[-1] > MIN_KNOT_SPACING_S:
            kept.append(T)
        kept[-1] = T
        dqc, qdc = _trapezoid_states(kept, dq, T, vcs, tas, acc)
        qc = q0 + dqc
        qc[-1], qdc[-1] = q1, 0.0           # kept[-1] is T: the segment ends at rest on q1
        times += [t0 + c for c in kept]
        qs += list(qc)
        qds += list(qdc)
        t0 += T
    if len(times) < 2:
        times.append(EMPTY_SWING_S)
        qs.append(postures[-1])
        qds.append(np.zeros(n))
    return np.array(times), np.array(qs), np.array(qds)


def straight_time_at(q0, q1, v, a, fraction: float) -> float:
    """When the straight rest-to-rest segment q0 -> q1 of `swing_trajectory` (one common
    trapezoid, the fastest the line allows) is `fraction` of the way along [s]."""
    dq = np.abs(np.asarray(q1, float) - np.asarray(q0, float))
    moving = dq > ZERO_DISPLACEMENT_RAD
    vs = float((np.asarray(v, float)[moving] / dq[moving]).min())
    as_ = float((np.asarray(a, float)[moving] / dq[moving]).min())
    T = float(bangbang_time(1.0, vs, as_))
    vc, ta = _trapezoid(1.0, T, vs, as_)
    f = min(max(float(fraction), 0.0), 1.0)
    ramp = 0.5 * as_ * ta * ta
    if f <= ramp:
        return math.sqrt(2.0 * f / as_)
    if f >= 1.0 - ramp:
        return T - math.sqrt(2.0 * (1.0 - f) / as_)
    return ta + (f - ramp) / vc


def overlapped_swing(postures, v, a, overlap: float = OVERLAP_FRACTION,
                     last_overlap_s: float = math.inf):
    """(the swing as a HermiteSpline, the time from which it is on its last segment
    alone): `swing_trajectory`'s
    segments superposed, each starting `overlap` of the shorter of it and the one
    before it early (0: `swing_trajectory` itself), the last at most last_overlap_s.

    Each segment is its own rest-to-rest profile (the last one straight), so the
    sum is piecewise quadratic, exact as a cubic Hermite on the union of the knots.
    A joint that keeps its direction at a wind-up passes it at speed; one that
    reverses turns before it (the superposed accelerations may pass the limits:
    the time parametriser slows the path there). Once the last segment's overlap
    is over, the swing is on the straight line onto the target.
    """
    postures = np.asarray(postures, float)
    segments = [swing_spline([q0, q1], v, a, straight_last=(k == len(postures) - 2))
                for k, (q0, q1) in enumerate(zip(postures[:-1], postures[1:]))
                if float(np.abs(q1 - q0).max()) > MIN_SEGMENT_MOVE_RAD]
    if len(segments) < 2:
        return swing_spline(postures, v, a), 0.0
    starts, t0 = [], 0.0
    for k, seg in enumerate(segments):
        if k:
            early = overlap * min(segments[k - 1].end_time(), seg.end_time())
            if k == len(segments) - 1:
                early = min(early, max(last_overlap_s, 0.0))
            t0 += segments[k - 1].end_time() - early
        starts.append(t0)
    knots = np.unique(np.concatenate([t + seg.t
                                      for t, seg in zip(starts, segments)]))
    keep = np.concatenate([[True], np.diff(knots) > MIN_KNOT_SPACING_S])
    knots = knots[keep]
    knots[-1] = starts[-1] + segments[-1].end_time()
    q = np.tile(postures[0], (len(knots), 1))
    qd = np.zeros_like(q)
    for t, seg in zip(starts, segments):
        tau = np.clip(knots - t, 0.0, seg.end_time())
        q += seg.eval(tau) - seg.q[0]
        inside = (knots > t) & (knots < t + seg.end_time())
        qd[inside] += seg.eval(tau[inside], 1)
    q[-1] = postures[-1]
    return HermiteSpline(knots, q, qd), starts[-2] + segments[-2].end_time()


def swing_path(postures, v, a, *, geometry: str = "synchronized") -> PiecewisePolynomial:
    """The geometric path of a swing through postures (rows), to be time-parametrised.

    "synchronized": the exact per-segment bang-bang swing (`swing_trajectory`, the
    last segment straight) read as a path q(s), s in seconds, stopping at each
    posture: timed by toppra it reaches the rest-to-rest bound. "through": the
    shape-preserving cubic (`make_path`), on which joints that keep their direction
    pass the wind-up without stopping (and may beat the bound). "overlap": the
    segments of "synchronized" blended (`overlapped_swing`), the last one, onto the
    target, straight from its start.
    """
    if geometry == "synchronized":
        return swing_trajectory(postures, v, a)
    if geometry == "through":
        return make_path(postures, v, a)
    if geometry == "overlap":
        return overlapped_swing(postures, v, a, last_overlap_s=0.0)[0]
    raise ValueError(f"unknown path geometry {geometry!r}; valid: {list(GEOMETRIES)}")
