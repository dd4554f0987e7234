"""A dō that is a curved plate, not a whole cylinder: the space behind its arc is not target.

The detector fits a curved plate (the front arc of a cylinder standing out of the
opponent's body) as a cylinder about the plate's centre of curvature, and the survey
leaves out the points near that cylinder's surface as the target's. Planned in that
cylinder, a dō strike from the side aims at its flank -- which is inside the body the
plate stands out of: the swing strikes the body, a foul. The camera tells the two
apart beside the arc's ends: a plate's edges meet the face it stands out of, so
just beyond each end, at the chord's depth, the camera sees that face; beyond a
whole cylinder's seen flank there is nothing at that depth (the body it stands in
front of is behind its axis). ``plate_backing`` measures the arc the camera sees
of a fitted cylinder and, when a face goes on from its ends, returns the box that
fills the cylinder behind the arc's chord: an obstacle (the body, or whatever holds
the plate), so that the valid part may meet the dō only on the arc it was seen on.
"""

from __future__ import annotations

import math

import numpy as np

from shunjun_drake.geometry import ObstacleBox

#: Points beside an end of the arc, at the chord's depth (within FACE_DEPTH_M), out to
#: FACE_BEYOND_M past the round, count as a face the plate stands out of when at least
#: FACE_POINTS of them are seen on one side [m].
FACE_DEPTH_M = 0.01
FACE_BEYOND_M = 0.005
FACE_GAP_M = 0.004
FACE_POINTS = 20
#: Points this near the fitted cylinder's surface are its own [m] ...
SHELL_M = 0.006
#: ... and the arc is theirs between these quantiles of their angles (flying pixels).
ARC_QUANTILE = 0.02
#: Fewest shell points for an arc to be measured.
MIN_POINTS = 30
#: The box behind the chord reaches this far beyond the cylinder's round and ends [m].
PAD_M = 0.012


def _frame(centre_C, axis_C):
    """(c, a, u0, v0): the axis point, the unit axis, the direction from the axis toward
    the camera (at the origin of C, perpendicular to the axis) and a x u0."""
    c = np.asarray(centre_C, float)
    a = np.asarray(axis_C, float) / np.linalg.norm(axis_C)
    u0 = -(c - (c @ a) * a)
    u0 /= np.linalg.norm(u0)
    return c, a, u0, np.cross(a, u0)


def _local(cloud_C, c, a, u0, v0):
    P = np.asarray(cloud_C, float)[..., :3].reshape(-1, 3)
    P = P[np.all(np.isfinite(P), axis=1)]
    d = P - c
    return d @ u0, d @ v0, d @ a


def seen_arc(cloud_C: np.ndarray, centre_C, axis_C, radius_m: float, length_m: float
             ) -> tuple[float, float] | None:
    """(first, last angle [rad]) of the points of the organized cloud (H, W, >=3, C) on
    the cylinder's surface, the angles about its axis from the direction toward the
    camera; None with fewer than MIN_POINTS."""
    c, a, u0, v0 = _frame(centre_C, axis_C)
    u, v, t = _local(cloud_C, c, a, u0, v0)
    on = (np.abs(np.hypot(u, v) - radius_m) <= SHELL_M) & (np.abs(t) <= 0.5 * length_m)
    if on.sum() < MIN_POINTS:
        return None
    lo, hi = np.quantile(np.arctan2(v[on], u[on]), [ARC_QUANTILE, 1.0 - ARC_QUANTILE])
    return float(lo), float(hi)


def face_beside(cloud_C: np.ndarray, centre_C, axis_C, radius_m: float, length_m: float,
                arc: tuple[float, float]) -> bool:
    """Whether the camera sees a face going on from an end of the seen `arc` at the
    chord's depth (FACE_POINTS or more points off the round, beside that end)."""
    c, a, u0, v0 = _frame(centre_C, axis_C)
    u, v, t = _local(cloud_C, c, a, u0, v0)
    rho = np.hypot(u, v)
    off = (np.abs(rho - radius_m) > SHELL_M) & (np.abs(t) <= 0.5 * length_m)
    for end in arc:
        # In the frame of that end: s along the chord outward, w toward the camera.
        e = np.array([math.cos(end), math.sin(end)])
        out = np.array([0.0, 1.0 if end > 0 else -1.0])
        side = out @ np.array([u, v])                # distance off the middle plane
        chord_u = radius_m * e[0]
        beside = (off & (np.abs(u - chord_u) <= FACE_DEPTH_M)
                  & (side >= abs(radius_m * e[1]) + FACE_GAP_M)
                  & (side <= radius_m + FACE_BEYOND_M))
        if beside.sum() >= FACE_POINTS:
            return True
    return False


def plate_backing(cloud_C: np.ndarray, centre_C, axis_C, radius_m: float, length_m: float,
                  margin_m: float = 0.0) -> ObstacleBox | None:
    """The box (in C) filling the fitted cylinder behind the chord of the arc the camera
    sees of it, when a face goes on from the arc's ends (a plate: `face_beside`); None
    for a whole cylinder or too few points. Its front face is the chord's plane: the
    seen arc is at most the plate's, so the box covers the body face its edges meet."""
    arc = seen_arc(cloud_C, centre_C, axis_C, radius_m, length_m)
    if arc is None or not face_beside(cloud_C, centre_C, axis_C, radius_m, length_m, arc):
        return None
    lo, hi = arc
    c, a, u0, v0 = _frame(centre_C, axis_C)
    mid = 0.5 * (lo + hi)
    u = math.cos(mid) * u0 + math.sin(mid) * v0  # toward the middle of the arc
    v = np.cross(a, u)
    front = radius_m * math.cos(0.5 * (hi - lo))  # the chord's plane, from the axis
    back = -(radius_m + PAD_M)
    half = np.array([0.5 * (front - back), radius_m + PAD_M, 0.5 * length_m + PAD_M])
    return ObstacleBox(c + 0.5 * (front + back) * u, np.column_stack([u, v, a]),
                       half + margin_m, margin_m, 0)


#: A seen box is cut back to a plate's chord only along an axis within this of the
#: plate's front direction [deg] ...
FACE_ALIGN_DEG = 15.0
#: ... and only when its measured front (its margin left out) is at most this in front
#: of the chord [m] (a part standing out in front of the plate is left as it is).
FACE_TOLERANCE_M = 0.012


def behind_plate(box: ObstacleBox, backing: ObstacleBox) -> ObstacleBox:
    """`box` with the margin it grew in front of a plate's chord cut back, when it is the
    face the plate stands out of.

    A seen box grows its uncertainty margin on every side (perception/obstacles.py; a box
    beside a target more, app/bout_survey.py): grown toward the camera, the face a
    curved-plate dō stands out of swallows the plate's arc, which stands only
    r (1 - cos(arc / 2)) (9-34 mm in the family) in front of it, and no strike at the dō
    is clear of it. In front of the chord, over the plate's footprint, there is only the
    plate (a valid target) and air: the camera saw it. So a box that meets the
    `backing` (`plate_backing`'s box, its front face the chord's plane), has an axis
    within FACE_ALIGN_DEG of the plate's front direction and whose measured front --
    without its margin -- is at most FACE_TOLERANCE_M in front of the chord has its front
    face moved back to the chord, never behind its measured front and never grown.
    Any other box is returned as it is."""
    u = backing.axes[:, 0]
    chord = backing.centre + backing.half_extents[0] * u
    grown = ObstacleBox(backing.centre, backing.axes, backing.half_extents + box.margin_m)
    if not _overlap(box, grown):
        return box
    dots = box.axes.T @ u
    k = int(np.argmax(np.abs(dots)))
    if abs(dots[k]) < math.cos(math.radians(FACE_ALIGN_DEG)):
        return box
    s = 1.0 if dots[k] > 0 else -1.0
    e = s * box.axes[:, k]
    h = float(box.half_extents[k])
    measured = h - box.margin_m
    at_chord = float((chord - box.centre) @ e)
    if measured > at_chord + FACE_TOLERANCE_M:
        return box
    front = min(h, max(measured, at_chord))
    if front >= h:
        return box
    half = box.half_extents.copy()
    half[k] = 0.5 * (front + h)
    return ObstacleBox(box.centre + 0.5 * (front - h) * e, box.axes, half, box.margin_m,
                       box.point_count)


def _overlap(a: ObstacleBox, b: ObstacleBox) -> bool:
    """Whether two oriented boxes overlap (the separating-axis test)."""
    axes = [a.axes[:, i] for i in range(3)] + [b.axes[:, i] for i in range(3)]
    axes += [np.cross(a.axes[:, i], b.axes[:, j]) for i in range(3) for j in range(3)]
    d = b.centre - a.centre
    for n in axes:
        if np.linalg.norm(n) < 1e-9:
            continue
        ra = np.abs(a.axes.T @ n) @ a.half_extents
        rb = np.abs(b.axes.T @ n) @ b.half_extents
        if abs(d @ n) > ra + rb:
            return False
    return True
