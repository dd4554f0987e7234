"""A curved-plate dō told from a whole cylinder by what the camera sees beside its arc
(perception/plate.py): the survey makes the fitted cylinder behind a plate's chord an
obstacle, so that a dō strike does not aim at a flank that is the opponent's body
(members 4 and 7 of the family at the sweep's first placement: `shinai_valid touched
opponent::body` in their dō strikes)."""

import math

import numpy as np
import pytest

from shunjun_drake.geometry import ObstacleBox
from shunjun_drake.perception.plate import behind_plate, face_beside, plate_backing, seen_arc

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


def _body_face_box(measured_front: float, margin: float) -> ObstacleBox:
    """A seen box of the face a plate stands out of (C: the camera toward -z of the
    face), 10 mm thick as measured, its front `measured_front` from the dō's axis toward
    the camera, grown by `margin` on every side (as obstacles.py and the survey grow it)."""
    centre = CENTRE + [0.0, 0.0, -(measured_front - 0.005)]
    return ObstacleBox(centre, np.eye(3), np.array([0.10, 0.08, 0.005]) + margin, margin, 900)


def test_the_face_a_plate_stands_out_of_gives_up_its_margin_over_the_arc():
    """Member 1 of the family: the body box's 14.5 mm margin covered the whole 84 deg
    arc (r 62 mm, 16 mm in front of the face), and every dō strike was refused as
    "only by touching an obstacle". Cut back to the chord, the arc's middle stands
    out of the face again; the face itself stays covered."""
    half = 40.0
    chord = RADIUS * math.cos(math.radians(half))
    backing = plate_backing(_cloud(half, chord, 0.09), CENTRE, AXIS, RADIUS, LENGTH)
    assert backing is not None
    margin = 0.0145
    face = _body_face_box(chord, margin)
    front = CENTRE + [0.0, 0.0, -RADIUS]                 # the middle of the arc
    assert face.distance(front[None])[0] < 0.004        # within the planner's clearance
    cut = behind_plate(face, backing)
    sagitta = RADIUS - chord                            # 16.4 mm
    assert cut.distance(front[None])[0] > sagitta - 0.003
    # Its back and sides keep their margin; the seen face itself is still inside it.
    assert np.allclose(cut.half_extents[:2], face.half_extents[:2])
    back_z = face.centre[2] + face.half_extents[2]
    assert abs(cut.centre[2] + cut.half_extents[2] - back_z) < 1e-12
    for x in (-0.09, 0.0, 0.09):
        assert cut.distance((CENTRE + [x, 0.0, -(chord - 0.001)])[None])[0] == 0.0


def test_a_box_measured_in_front_of_the_chord_keeps_its_margin():
    """Never behind its measured front: a face measured 8 mm in front of the chord is
    cut to there; a part standing 30 mm in front of it (not the face) is left whole."""
    half = 45.0
    chord = RADIUS * math.cos(math.radians(half))
    backing = plate_backing(_cloud(half, chord, 0.09), CENTRE, AXIS, RADIUS, LENGTH)
    near = behind_plate(_body_face_box(chord + 0.008, 0.01), backing)
    assert abs(-(near.centre[2] - near.half_extents[2] - CENTRE[2]) - (chord + 0.008)) < 1e-9
    ahead = _body_face_box(chord + 0.03, 0.01)
    assert behind_plate(ahead, backing) is ahead


def test_a_box_away_from_the_plate_or_turned_is_left_as_it_is():
    half = 45.0
    chord = RADIUS * math.cos(math.radians(half))
    backing = plate_backing(_cloud(half, chord, 0.09), CENTRE, AXIS, RADIUS, LENGTH)
    far = _body_face_box(chord, 0.01)
    far = ObstacleBox(far.centre + [0.4, 0.0, 0.0], far.axes, far.half_extents, 0.01, 900)
    assert behind_plate(far, backing) is far
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    turned = _body_face_box(chord, 0.01)
    turned = ObstacleBox(turned.centre, np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
                         turned.half_extents, 0.01, 900)
    assert behind_plate(turned, backing) is turned


@pytest.mark.slow
def test_member_1s_surveyed_body_box_leaves_its_plate_do_clear_and_covers_its_face():
    """The sweep's first placement of member 1 (a plate dō, r 62 mm, 84 deg arc), surveyed
    by the simulated camera: the seen body box grown 14.5 mm held every point of the arc
    (41 of 41). Now no seen box but the backing comes within 8 mm of the arc's middle,
    and the true body's front face is still inside the boxes."""
    from shunjun_drake.app.bout_survey import survey_look
    from shunjun_drake.app.match import CalibrationStep
    from shunjun_drake.app.sweep import SweepOptions, draw_placements, opponent_scenario
    from shunjun_drake.calibration import apply_calibration
    from shunjun_drake.scene.family import opponent_member
    from shunjun_drake.scene.placement import X_WA
    from shunjun_drake.station.scenario import controller_robot, load_scenario
    from tests.test_bout import true_calibration

    scenario = opponent_scenario(load_scenario("sim_camera"), 1,
                                 draw_placements(SweepOptions(placements=1))[0])
    cal = true_calibration(scenario.robot)
    robot = apply_calibration(controller_robot(scenario), cal)
    survey = survey_look(scenario, CalibrationStep(cal, robot, 0, math.nan, math.nan, math.nan,
                                                   math.nan, 0.0, None))
    spec = opponent_member(1)
    do = spec.target("do")
    X_AO = X_WA.inverse() @ scenario.opponent.X_WO()
    half = math.radians(do.arc_deg / 2)
    c = np.asarray(do.xyz_O)
    arc = np.array([X_AO @ (c + do.radius_m * np.array([math.cos(a), math.sin(a), 0.0]))
                    for a in np.linspace(-half, half, 41)])
    boxes = survey.obstacles.boxes
    backing = [b for b in boxes if b.point_count == 0 and b.margin_m == 0.0
               and abs(b.half_extents[1] - (do.radius_m + 0.012)) < 0.005]
    assert len(backing) == 1
    seen = [b for b in boxes if b.point_count > 0]
    middle = arc[15:26]                                  # within +-11 deg of the middle
    assert min(float(b.distance(middle).min()) for b in seen) > 0.008
    body = next(p for p in spec.parts if p.name == "body")
    dx, dy, dz = body.size
    ys, zs = np.meshgrid(np.linspace(-dy / 2, dy / 2, 21), np.linspace(-dz / 2, dz / 2, 21))
    face = np.array([X_AO @ np.array([dx / 2, y, z + body.xyz[2]])
                     for y, z in zip(ys.ravel(), zs.ravel())])
    assert np.min([b.distance(face) for b in boxes], axis=0).max() == 0.0
