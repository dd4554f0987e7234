"""A strike through the target: the swing meets it at a set tip speed and stops beyond it.

The strike posture (the IK's, the shinai `depth_m` into the target) is not where
the swing stops: the path goes on, along the direction it came in (its last
segment's, in joint space), to a follow-through posture far enough beyond for
the joints to stop from the contact speed at their acceleration limits, but no
deeper into the target than the penetration bound. The swing is timed from rest
through the strike posture at the path speed that gives the set tip speed (or the
most the limits and the follow-through allow) to rest at the follow-through
(`ToppraParametrizer.parametrize_through`). In the simulation (and on the mat)
the target stops the shinai at its surface; the servos press on toward the
follow-through until the swing returns.

* `strike_direction` -- the technique's direction at the strike posture (into the
  target: from the shinai's axis to the target's centre; a thrust's, the shinai's);
* `follow_through` -- the follow-through posture and the depth it reaches;
* `through_path` -- the path home -> wind-up(s) -> strike posture -> follow-through,
  the path parameter of the strike posture on it and where its straight approach
  onto the target begins;
* `cruise_cap` -- the cap on the path speed that makes the swing cruise into the
  target at the contact speed;
* `tip_velocity` -- the shinai tip's velocity along a timed swing.
"""

from __future__ import annotations

import numpy as np

from shunjun_drake.kinematics import forward_kinematics, tip_jacobian
from shunjun_drake.planning.certify import contact_gap, valid_part_depth
from shunjun_drake.planning.ik import StrikePosture
from shunjun_drake.planning.path import (
    GEOMETRIES,
    make_path,
    overlapped_swing,
    straight_time_at,
    swing_spline,
)
from shunjun_drake.rules import TECHNIQUE_TARGET

#: The follow-through reaches this much beyond the joints' stopping distance from the
#: contact speed (the timing's grid and the limit fraction cost a little).
STOPPING_MARGIN = 2.0
#: Points along the follow-through direction its depth into the target is looked at.
DEPTH_SAMPLES = 41
#: The follow-through keeps this far inside the joint limits [rad].
LIMIT_MARGIN_RAD = 0.01
#: A follow-through shorter than this in joint space is none [rad].
MIN_FOLLOW_THROUGH_RAD = 1e-3
#: Samples of the last segment the strike posture and the first touch are looked for
#: among (and interpolated between).
SEGMENT_SAMPLES = 201
#: The blend of an "overlap" path into its last segment ends at least this long (in the
#: segment's own timing) before the strike posture [s].
STRAIGHT_APPROACH_S = 0.03
#: ... and a thrust's, this fraction of its way from the pull-back to the strike posture
#: (the last 56 mm of a 70 mm thrust straight).
THRUST_STRAIGHT_FRACTION = 0.8
#: The swing cruises into the target at the contact speed for this long [s]: the
#: servos lag the plan by up to v / (2 a) (~35 ms at the shoulder).
CRUISE_S = 0.05


def strike_direction(model, posture: StrikePosture) -> np.ndarray:
    """Unit direction of the blow at the strike posture, in A: from the point of the
    shinai's axis nearest the target centre toward the centre (a thrust: the shinai's
    own direction)."""
    robot = model.robot
    p, R = forward_kinematics(posture.q_true, robot.lengths3_m)
    axis = R[5][:, 2]
    if posture.technique == "tsuki":
        return axis
    wrist = p[4]
    C = np.asarray(posture.target_A, float)
    foot = wrist + float((C - wrist) @ axis) * axis
    n = C - foot
    return n / np.linalg.norm(n)


def follow_through(model, posture: StrikePosture, q_from, contact_speed_m_s: float,
                   velocity_limit, acceleration_limit, max_penetration_m: float, *,
                   scale: float = 1.0, of_radius: float = 0.0):
    """The follow-through posture [servo rad] beyond the strike posture along the
    direction from q_from (the wind-up or pull-back before it), and the deepest its
    valid part goes into the target [m]; None when there is no room for one.

    Far enough for each joint to stop from the speed the contact speed asks of it
    (at most its velocity limit; STOPPING_MARGIN more), shortened to stay within
    max_penetration_m of depth (and, when `of_radius` > 0, that fraction of the target's
    radius) and inside the joint limits; `scale` of that.
    """
    robot = model.robot
    shape = model.shapes.get(TECHNIQUE_TARGET[posture.technique])
    if of_radius > 0 and shape is not None:
        max_penetration_m = min(max_penetration_m, of_radius * shape.radius_m)
    q_c = np.asarray(posture.q_servo, float)
    d = q_c - np.asarray(q_from, float)
    if np.linalg.norm(d) < MIN_FOLLOW_THROUGH_RAD:
        return None
    u = d / np.linalg.norm(d)
    gain = float(np.linalg.norm(tip_jacobian(q_c, robot.lengths3_m, robot.offsets) @ u))
    a = np.asarray(acceleration_limit, float)
    moving = np.abs(u) > 1e-9
    # The joint-space speed along u the contact asks for, or the most the limits allow.
    rate = min(contact_speed_m_s / max(gain, 1e-9),
               float(np.min(np.asarray(velocity_limit, float)[moving] / np.abs(u[moving]))))
    stop = scale * STOPPING_MARGIN * float(np.max(np.abs(u[moving]) * rate ** 2
                                                  / (2.0 * a[moving])))
    # Inside the joint limits along u.
    lo, hi = robot.lower + LIMIT_MARGIN_RAD, robot.upper - LIMIT_MARGIN_RAD
    with np.errstate(divide="ignore"):
        room = np.where(u > 0, (hi - q_c) / u, np.where(u < 0, (lo - q_c) / u, np.inf))
    reach = min(stop, float(room.min()))
    if reach < MIN_FOLLOW_THROUGH_RAD:
        return None
    lam = np.linspace(0.0, reach, DEPTH_SAMPLES)
    depth = valid_part_depth(model, q_c + lam[:, None] * u, posture)
    over = np.nonzero(depth > max_penetration_m)[0]
    if len(over):
        k = int(over[0])
        if k == 0:
            return None
        # The last sample within the bound, refined linearly to the bound.
        f = (max_penetration_m - depth[k - 1]) / max(depth[k] - depth[k - 1], 1e-12)
        reach = float(lam[k - 1] + f * (lam[k] - lam[k - 1]))
        if reach < MIN_FOLLOW_THROUGH_RAD:
            return None
        depth = valid_part_depth(model, q_c + np.linspace(0.0, reach, DEPTH_SAMPLES)[:, None] * u,
                                 posture)
    return q_c + reach * u, float(depth.max())


def through_path(postures_servo, q_follow, v, a, *, geometry: str, thrust: bool = False):
    """(path, s of the strike posture, s from which the path is on its last segment alone):
    the swing's path on through the strike posture (the last of postures_servo) to
    q_follow. "synchronized": rest-to-rest bang-bang segments, the last one straight
    on to the follow-through; "overlap": the same segments blended
    (path.overlapped_swing), the blend into the last one over STRAIGHT_APPROACH_S
    before the strike posture (a `thrust`'s over the first 1 - THRUST_STRAIGHT_FRACTION
    of its way from the pull-back); "through": the shape-preserving cubic through
    every posture and the follow-through."""
    postures = np.asarray(postures_servo, float)
    q_c, q_w = postures[-1], postures[-2]
    if geometry == "through":
        path = make_path(np.vstack([postures, q_follow]), v, a)
        b = path.get_segment_times()
        return path, float(b[-2]), float(b[-3])
    if geometry == "synchronized":
        path = swing_spline(np.vstack([postures[:-1], q_follow]), v, a)
        s_from = _last_time_at(path, q_w)
    elif geometry == "overlap":
        # Where the blend into the last segment must end, in the segment's own time:
        # the shinai comes in along the strike's line.
        seg = np.asarray(q_follow) - q_w
        at = float((q_c - q_w) @ seg / float(seg @ seg))
        blend_s = (straight_time_at(q_w, q_follow, v, a, at * (1.0 - THRUST_STRAIGHT_FRACTION))
                   if thrust else straight_time_at(q_w, q_follow, v, a, at) - STRAIGHT_APPROACH_S)
        path, s_from = overlapped_swing(np.vstack([postures[:-1], q_follow]), v, a,
                                        last_overlap_s=blend_s)
    else:
        raise ValueError(f"unknown path geometry {geometry!r}; valid: {list(GEOMETRIES)}")
    # The strike posture lies on the straight last segment: where its fraction of
    # the segment is reached.
    s = np.linspace(s_from, path.end_time(), SEGMENT_SAMPLES)
    seg = np.asarray(q_follow) - q_w
    frac = (path.vector_values(s).T - q_w) @ seg / float(seg @ seg)
    target = float((q_c - q_w) @ seg / float(seg @ seg))
    return path, float(np.interp(target, np.maximum.accumulate(frac), s)), s_from


def _last_time_at(path, q) -> float:
    """The last knot of path at q (the wind-up or pull-back before the strike), or its start."""
    b = np.asarray(path.get_segment_times())
    at = np.nonzero(np.abs(path.vector_values(b).T - q).max(axis=1) < 1e-9)[0]
    return float(b[at[-1]]) if len(at) else float(b[0])


def first_touch(model, path, s_strike: float, s_from: float, posture: StrikePosture) -> float:
    """The path parameter of the path's first touch of the target between s_from (where
    the last segment begins) and s_strike (the contact is planned at speed there), or
    s_strike if none is found."""
    s = np.linspace(s_from, float(path.end_time()), SEGMENT_SAMPLES)
    s = s[s <= s_strike]
    if len(s) < 2:
        return s_strike
    gap = contact_gap(model, path.vector_values(s).T, posture)
    hit = np.nonzero(gap <= 0)[0]
    if not len(hit):
        return s_strike
    k = int(hit[0])
    if k == 0:
        return float(s[0])
    # Between the samples, where the gap's line crosses zero.
    return float(s[k - 1] + (s[k] - s[k - 1]) * gap[k - 1] / (gap[k - 1] - gap[k]))


def tip_velocity(model, traj, t) -> np.ndarray:
    """The shinai tip's velocity in A at times t along traj (servo angles) [m/s]."""
    robot = model.robot
    t = np.atleast_1d(np.asarray(t, float))
    q = traj.vector_values(t).T
    qd = traj.derivative(1).vector_values(t).T
    J = tip_jacobian(q, robot.lengths3_m, robot.offsets)
    return np.einsum("nij,nj->ni", J, qd)


def cruise_cap(model, path, s_touch: float, sd_touch: float, contact_speed_m_s: float):
    """speed_cap(s) for `ToppraParametrizer.parametrize_through`: over the last CRUISE_S
    before the touch (at its path speed sd_touch), the path speed at which the tip moves
    at the contact speed; no bound before that. The swing cruises into the target:
    servos that lag the plan meet it at the contact speed, not braking from a faster
    one."""
    robot = model.robot
    s_lo = s_touch - sd_touch * CRUISE_S

    def cap(s):
        s = np.asarray(s, float)
        out = np.full(len(s), np.inf)
        inside = s >= s_lo
        if inside.any():
            q = path.vector_values(s[inside]).T
            dq = path.derivative(1).vector_values(s[inside]).T
            J = tip_jacobian(q, robot.lengths3_m, robot.offsets)
            gain = np.linalg.norm(np.einsum("nij,nj->ni", J, dq), axis=1)
            out[inside] = contact_speed_m_s / np.maximum(gain, 1e-12)
        return out

    return cap
