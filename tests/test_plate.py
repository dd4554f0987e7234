"""A curved-plate dō told from a whole cylinder by what the camera sees beside its arc
(perception/plate.py): the survey makes the fitted cylinder behind a plate's chord an
obstacle, so that a dō strike does not aim at a flank that is the opponent's body
(members 4 and 7 of the family at the sweep's first placement: `shinai_valid touched
opponent::body` in their dō strikes)."""

import math

import numpy as np

from shunjun_drake.perception.plate import face_beside, plate_backing, seen_arc

#: The dō's axis point in C (0.5 m ahead of the camera), its axis (C's y: vertical).
CENTRE = np.array([0.0, 0.0, 0.5])
AXIS = np.array([0.0, 1.0, 0.0])
RADIUS, LENGTH = 0.07, 0.12


def _cloud(half_arc_deg: float, face_depth: float, face_to: float) -> np.ndarray:
    """Points (N, 1, 3) in C: the arc of the cylinder within +-half_arc_deg of the camera's
    direction (a 1.5 mm grid of heights, 1 deg steps) and a flat face at depth
    `face_depth` from the axis (toward the camera), from the arc's ends out to
    `face_to` sideways -- the body a plate stands out of, or behind a cylinder."""
    heights = np.arange(-LENGTH / 2, LENGTH / 2, 0.0015)
    pts = []
    for a in np.radians(np.arange(-half_arc_deg, half_arc_deg + 0.1, 1.0)):
        for h in heights:
            pts.append(CENTRE + [RADIUS * math.sin(a), h, -RADIUS * math.cos(a)])
    end = RADIUS * math.sin(math.radians(half_arc_deg)) if face_depth > 0 else RADIUS
    for s in (-1, 1):
        for x in np.arange(end + 0.001, face_to, 0.0015):
            for h in heights:
                pts.append(CENTRE + [s * x, h, -face_depth])
    return np.asarray(pts)[:, None, :]


def test_a_plate_is_boxed_behind_its_chord():
    half = 45.0
    chord = RADIUS * math.cos(math.radians(half))      # the body face the edges meet
    cloud = _cloud(half, chord, 0.09)
    lo, hi = seen_arc(cloud, CENTRE, AXIS, RADIUS, LENGTH)
    assert abs(math.degrees(hi - lo) - 2 * half) < 6.0
    assert face_beside(cloud, CENTRE, AXIS, RADIUS, LENGTH, (lo, hi))
    box = plate_backing(cloud, CENTRE, AXIS, RADIUS, LENGTH)
    assert box is not None
    # The cylinder's flank (where a dō strike from the side would aim) is in the box ...
    flank = CENTRE + [RADIUS, 0.0, 0.0]
    assert box.distance(flank[None])[0] == 0.0
    # ... and so is the body face just behind the chord, beside the plate ...
    assert box.distance((CENTRE + [0.06, 0.0, -(chord - 0.002)])[None])[0] == 0.0
    # ... but the middle of the arc, the valid surface, stays out of it (by its sagitta).
    front = CENTRE + [0.0, 0.0, -RADIUS]
    assert box.distance(front[None])[0] > 0.9 * (RADIUS - chord)


def test_a_whole_cylinder_in_front_of_a_body_is_not_a_plate():
    """Its flanks graze the camera's rays at +-60 deg; the body is behind its axis."""
    cloud = _cloud(60.0, -0.6 * RADIUS, 0.10)
    arc = seen_arc(cloud, CENTRE, AXIS, RADIUS, LENGTH)
    assert arc is not None and abs(math.degrees(arc[1] - arc[0]) - 120.0) < 6.0
    assert not face_beside(cloud, CENTRE, AXIS, RADIUS, LENGTH, arc)
    assert plate_backing(cloud, CENTRE, AXIS, RADIUS, LENGTH) is None


def test_too_few_points_measure_no_arc():
    cloud = _cloud(45.0, RADIUS * math.cos(math.radians(45.0)), 0.09)[:20]
    assert seen_arc(cloud, CENTRE, AXIS, RADIUS, LENGTH) is None
    assert plate_backing(cloud, CENTRE, AXIS, RADIUS, LENGTH) is None
