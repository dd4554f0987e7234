"""What a timed swing is checked for before it is a plan.

* `certify` -- every position, velocity and acceleration limit, exactly per piece
  and on a dense resampling (`limit_report`); time is stretched (never the path)
  until the swing passes, and what cannot be fixed is refused.
* how the approach meets the target, in the package's forward kinematics:
  `contact_time` (its first touch; `contact_gap` at given postures),
  `penetration_profile` and
  `deepest_penetration` (how deep the valid part goes in, `valid_part_depth` at
  given postures), and
  `tsuki_first_touch_from_tip` (where along the shinai a thrust first touches).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shunjun_drake.errors import JointLimitError
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.ik import StrikePosture
from shunjun_drake.planning.spline import HermiteSpline, sample_times
from shunjun_drake.planning.timing import InfeasibleTimingError
from shunjun_drake.rules import TECHNIQUE_TARGET

#: Default spacing of the dense resampling [s].
CHECK_DT_S = 1e-3
#: Stretch time at most this much in total before refusing the swing.
MAX_STRETCH = 1.5
#: Stretch rounds before refusing (one usually suffices: the stretch is computed).
STRETCH_ROUNDS = 4
#: Each stretch is this much more than the limits ask, so rounding cannot leave the
#: stretched swing a hair over them.
STRETCH_MARGIN = 1.002
#: A swing may leave the position limits by this much (rounding) [rad].
POSITION_TOLERANCE_RAD = 1e-6
#: The first contact is looked for over this last part of the approach [s] ...
CONTACT_WINDOW_S = 0.15
#: ... at this many evenly spaced samples (1 ms apart).
CONTACT_SAMPLES = 151
#: A thrust's first touch is looked for over this last part of the approach [s] ...
TSUKI_TOUCH_WINDOW_S = 0.2
#: ... at this many evenly spaced samples (1 ms apart) ...
TSUKI_TOUCH_SAMPLES = 201
#: ... and this many evenly spaced points along the valid part, from the tip.
VALID_PART_POINTS = 41
#: Sample spacing of the penetration profile [s].
PENETRATION_DT_S = 1e-3


@dataclass
class LimitReport:
    """Worst use of each limit over a dense resampling (1.0 = at the limit)."""
    max_velocity_ratio: float
    max_acceleration_ratio: float
    position_margin_rad: float
    samples: int
    time_scale: float = 1.0


def limit_report(traj, lower, upper, v, a, dt_s: float = CHECK_DT_S, *,
                 dense: bool = True, extremes=None) -> LimitReport:
    """Worst use of every limit by traj (a HermiteSpline or a C1 piecewise-cubic
    PiecewisePolynomial): exact per piece (a cubic's extremes; `extremes`: traj's
    HermiteSpline.extremes(), when already found), and, with `dense`, on a resampling
    every dt_s (plus both sides of every break) as a cross-check."""
    spline = HermiteSpline.from_trajectory(traj)
    qmin, qmax, vmax, amax = extremes if extremes is not None else spline.extremes()
    t = np.zeros(0)
    if dense:
        t = sample_times(spline, dt_s, with_breaks=True)
        q, qd, qdd = spline.eval_all(t)
        qmin, qmax = np.minimum(qmin, q.min(axis=0)), np.maximum(qmax, q.max(axis=0))
        vmax = np.maximum(vmax, np.abs(qd).max(axis=0))
        amax = np.maximum(amax, np.abs(qdd).max(axis=0))
    margin = float(min((qmin - np.asarray(lower)).min(), (np.asarray(upper) - qmax).min()))
    return LimitReport(float((vmax / v).max()), float((amax / a).max()), margin, len(t))


def certify(traj, lower, upper, v, a, *, dt_s: float = CHECK_DT_S,
            max_stretch: float = MAX_STRETCH) -> tuple[HermiteSpline, LimitReport]:
    """Check traj (exactly per piece and densely) against every limit; stretch time
    until it passes, or raise. Returns the (stretched) swing as a HermiteSpline."""
    v, a = np.asarray(v, float), np.asarray(a, float)
    traj = HermiteSpline.from_trajectory(traj)
    scale = 1.0
    for _ in range(STRETCH_ROUNDS):
        # The exact per-piece extremes find the stretch; the dense resampling
        # cross-checks the one that passes.
        extremes = traj.extremes()
        rep = limit_report(traj, lower, upper, v, a, dt_s, dense=False, extremes=extremes)
        k = max(rep.max_velocity_ratio, math.sqrt(rep.max_acceleration_ratio))
        if k <= 1.0:
            rep = limit_report(traj, lower, upper, v, a, dt_s, extremes=extremes)
            k = max(rep.max_velocity_ratio, math.sqrt(rep.max_acceleration_ratio))
        if rep.position_margin_rad < -POSITION_TOLERANCE_RAD:
            raise JointLimitError(f"the swing leaves the joint limits by "
                                  f"{-rep.position_margin_rad:.4f} rad; refused")
        if k <= 1.0:
            rep.time_scale = scale
            return traj, rep
        k *= STRETCH_MARGIN
        scale *= k
        if scale > max_stretch:
            break
        traj = traj.time_scaled(k)
    raise InfeasibleTimingError(f"the timed swing exceeds its limits (velocity x"
                                f"{rep.max_velocity_ratio:.3f}, acceleration x"
                                f"{rep.max_acceleration_ratio:.3f}) even stretched {scale:.2f}x")


def contact_time(model, approach, posture: StrikePosture) -> float:
    """First time the aimed contact's distance reaches the touching distance."""
    T = approach.end_time()
    t = np.linspace(max(0.0, T - CONTACT_WINDOW_S), T, CONTACT_SAMPLES)
    hit = np.nonzero(contact_gap(model, approach.vector_values(t).T, posture) <= 0)[0]
    return float(t[hit[0]]) if len(hit) else T


def contact_gap(model, q, posture: StrikePosture) -> np.ndarray:
    """The aimed contact's gap at each posture q (rows, servo angles) [m]: the tip's
    from the men for a thrust, else the shinai's from the target (<= 0: touching)."""
    robot = model.robot
    p, R = forward_kinematics(np.atleast_2d(q), robot.lengths3_m, robot.offsets)
    C = posture.target_A
    if posture.technique == "tsuki":
        return np.linalg.norm(p[:, 5] - C, axis=1) - model.shapes["men"].radius_m
    w, ax = p[:, 4], R[:, 5, :, 2]
    s = np.clip(np.einsum("ij,ij->i", C - w, ax), 0, robot.wrist_to_tip_m)
    foot = w + s[:, None] * ax
    radius = model.shapes[posture_target_name(posture)].radius_m
    return np.linalg.norm(C - foot, axis=1) - radius - robot.shinai_radius_m


def tsuki_first_touch_from_tip(model, approach, posture: StrikePosture) -> float:
    """Where along the shinai (from the tip) the valid part first touches the men [m].

    The tip is aimed at the men, but a swing that comes in from the side can
    touch it first with the side of the shinai: a wrong-part tsuki.
    """
    robot = model.robot
    T = approach.end_time()
    t = np.linspace(max(0.0, T - TSUKI_TOUCH_WINDOW_S), T, TSUKI_TOUCH_SAMPLES)
    q = approach.vector_values(t).T
    p, R = forward_kinematics(q, robot.lengths3_m, robot.offsets)
    u = np.linspace(0.0, robot.valid_part_m, VALID_PART_POINTS)                    # back from the tip
    # |tip - u axis - C|^2 = |r|^2 - 2 u (r . axis) + u^2 (r = tip - C, axis a unit vector):
    # the points' distances without the (samples, points, 3) array.
    r = p[:, 5] - np.asarray(posture.target_A, float)
    along = np.einsum("ij,ij->i", r, R[:, 5, :, 2])
    d2 = np.einsum("ij,ij->i", r, r)[:, None] - 2.0 * along[:, None] * u[None, :] + u * u
    gap = (np.sqrt(np.maximum(d2, 0.0)) - model.shapes["men"].radius_m
           - robot.shinai_radius_m)
    touching = np.nonzero((gap <= 0).any(axis=1))[0]
    if not len(touching):
        return 0.0
    k = touching[0]
    return float(u[np.argmin(gap[k])])


def deepest_penetration(model, approach, posture: StrikePosture,
                        dt_s: float = PENETRATION_DT_S):
    """(depth [m], time [s]) of the deepest the valid part goes into the target along
    the approach, the valid part being the flat-ended cylinder it is in the scene and
    the target a sphere of its radius round its centre (for the do, a lower bound of
    the cylinder's depth)."""
    t, depth, _ = penetration_profile(model, approach, posture, dt_s)
    k = int(np.argmax(depth))
    return float(depth[k]), float(t[k])


def penetration_profile(model, approach, posture: StrikePosture,
                        dt_s: float = PENETRATION_DT_S):
    """Sample times, the valid part's depth into the target (negative: the gap) and
    the joint angles along the approach (see deepest_penetration)."""
    T = approach.end_time()
    t = np.arange(0.0, T, dt_s)
    t = np.append(t, T)
    q = approach.vector_values(t).T
    return t, valid_part_depth(model, q, posture), q


def valid_part_depth(model, q, posture: StrikePosture) -> np.ndarray:
    """How deep the valid part goes into the target at each posture q (rows, servo
    angles) [m] (negative: the gap; see deepest_penetration)."""
    robot = model.robot
    p, R = forward_kinematics(np.atleast_2d(q), robot.lengths3_m, robot.offsets)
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
    return model.shapes[posture_target_name(posture)].radius_m - dist


def posture_target_name(posture: StrikePosture) -> str:
    return TECHNIQUE_TARGET[posture.technique]
