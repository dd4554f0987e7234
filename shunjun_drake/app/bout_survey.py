"""The start of a bout: survey the opponent and plan against what was measured.

`survey_look` is match.look over a few frames: with the arm raised out of the
camera's view it fuses the frames into the opponent's profile (perception/survey.py:
each target's measured shape, size, centre and axis) and boxes the non-target
clusters of the frame that saw the most targets (perception/obstacles.py, their
uncertainty margin included) and, behind a dō the camera sees only an arc of (a
curved plate fitted as a cylinder), the cylinder's part behind the arc's chord
(perception/plate.py; the seen face the plate stands out of is cut back to that
chord, its margin grown over the plate's arc left out: `behind_plate`), and behind
the kote along its axis the forearm it hides (`behind_kote`), and from the kote's
front end the fan of sticks its shinai may be, unseen, where the depth image leaves it
possible (perception/hidden.py: a guard held low points it out of the image's bottom;
`hidden_shinai_A`, the model's ``hidden_sticks``), all in A through the calibration.
`measured_model` builds the planning model on it: the opponent placed by
`fit_opponent` (the frame O), its targets the measured ones and its obstacles the
seen boxes (scene/measured.py); the shipped opponent model stands in only for a
target the survey did not see, and entirely when it saw none.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from scipy.spatial import cKDTree

from shunjun_drake import scene
from shunjun_drake.app.match import CalibrationStep, LookStep, fit_opponent, look_simulator
from shunjun_drake.calibration.system import obstacles_to_arm, target_to_arm
from shunjun_drake.errors import PerceptionError
from shunjun_drake.geometry import HiddenSticks, ObstacleBox, ObstacleSet
from shunjun_drake.perception.config import DetectorConfig
from shunjun_drake.perception.detector import detect_targets
from shunjun_drake.perception.hidden import hidden_shinai, kote_front_C, own_capsules_C
from shunjun_drake.perception.obstacles import ObstacleConfig, find_obstacles
from shunjun_drake.perception.plate import behind_plate, plate_backing
from shunjun_drake.perception.segmentation import colour_classes
from shunjun_drake.perception.survey import survey_opponent
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.strike import PlannerOptions
from shunjun_drake.robot import CHUDAN_RAD
from shunjun_drake.rules import TARGET_KINDS
from shunjun_drake.scene.measured import MeasuredTarget, measured_opponent
from shunjun_drake.scene.placement import target_centre_A
from shunjun_drake.station.scenario import Scenario

#: Frames the survey fuses, this far apart [s] (the camera's noise differs in each).
SURVEY_FRAMES = 3
SURVEY_SPACING_S = 0.2
#: The survey's boxes split deeper than a frame's in the bout (an L of the body and
#: its neck is two boxes, not one round the empty corner): it is done once.
SURVEY_OBSTACLES = ObstacleConfig(max_splits=5, min_split_gain=0.2)
#: A point this near a measured target's shape is the target's (its shaded rim) [m] ...
TARGET_PAD_M = 0.012
#: ... and along a cylinder's or box's axis this much farther [m].
TARGET_END_PAD_M = 0.015
#: A seen box within this of a measured target's surface [m] ...
NEAR_TARGET_M = 0.03
#: ... grows this much away from the camera and toward the target (the part may go on
#: hidden behind the target: `grown_toward`) [m].
OCCLUDED_M = 0.008
#: Behind the kote, along its axis away from the camera, this deep is taken to be the
#: forearm it is worn on [m] (hidden behind the kote; the family's reach the kote's far
#: end) ...
KOTE_SHADOW_M = 0.04
#: ... this half width [m]: the family's forearms are 20-35 mm thick. Not the kote's
#: (30-80 mm across, worn over the forearm): a box as thick as the kote right behind a
#: short one (member 5: 30 mm long, 58 across) left the shinai no posture on it between
#: that box and the tsuba's. (Member 5's kote is still refused: the swing to it passes
#: the tsuba's box, and on the true model it has under 4 mm to spare beyond the clearance.)
FOREARM_HALF_M = 0.018
#: A strike at a measured opponent takes the valid part at most this fraction of the
#: target's radius into it (measured_planner_options).
FOLLOW_THROUGH_OF_RADIUS = 0.5
#: A strike at a measured opponent is aimed at the survey's centre of its target when the
#: frame's lies within this of it (it stands where surveyed; PlannerOptions.survey_aim_m) [m].
SURVEY_AIM_M = 0.01
#: The colour every other point is given for the obstacle pass (no target colour).
GREY = 128.0


@dataclass
class SurveyStep:
    """What the start of a bout measured: the look (targets in A), the measured
    targets and seen boxes (A), and the frames fused."""
    look: LookStep
    targets: list = field(default_factory=list)        # scene.measured.MeasuredTarget
    obstacles: ObstacleSet = field(default_factory=lambda: ObstacleSet(frame="A"))
    frames: int = 0
    hidden: HiddenSticks | None = None      # where the kote's shinai may be, unseen


def survey_look(scenario: Scenario, cal: CalibrationStep, *, frames: int = SURVEY_FRAMES
                ) -> SurveyStep:
    """Look at the opponent over `frames` frames with the arm raised and measure it."""
    station, simulator, context = look_simulator(scenario)
    clouds, q = [], None
    for k in range(frames):
        simulator.AdvanceTo(0.05 + k * SURVEY_SPACING_S)
        clouds.append(station.GetOutputPort("point_cloud_C").Eval(context).copy())
        q = station.GetOutputPort("position_measured").Eval(context).copy()
    T = cal.calibration.transform()
    X_AC = RigidTransform(RotationMatrix(T.R.T), T.camera_position_A())
    config = DetectorConfig()
    try:
        profile = survey_opponent(clouds, config, robot=cal.robot, q=q, X_AC=X_AC)
    except PerceptionError:
        return SurveyStep(LookStep({}, {}, float("nan"), list(TARGET_KINDS)), frames=frames)
    # The frame that saw the most targets gives the look's targets and the boxes.
    found = [detect_targets(c, config, robot=cal.robot, q=q, X_AC=X_AC) for c in clouds]
    best = int(np.argmax([len({t.kind for t in f if t.kind in TARGET_KINDS}) for f in found]))
    targets_A = {}
    for t in found[best]:
        if t.kind in TARGET_KINDS and (t.kind not in targets_A
                                       or t.point_count > targets_A[t.kind].point_count):
            targets_A[t.kind] = target_to_arm(t, T)
    measured = []
    for kind, tp in profile.targets.items():
        centre_A = T.to_arm(np.asarray(tp.position_C, float))
        axis_C = np.asarray(tp.axis_C, float)
        axis_A = T.M_AC @ axis_C if np.linalg.norm(axis_C) > 0 else np.array([0.0, 0.0, 1.0])
        measured.append(MeasuredTarget(kind, tp.shape, tp.radius_m, tp.length_m,
                                       tuple(float(v) for v in centre_A),
                                       tuple(float(v) for v in axis_A / np.linalg.norm(axis_A))))
        if kind in targets_A:       # the fused centre: steadier than one frame's
            targets_A[kind] = dataclasses.replace(targets_A[kind], position_A=centre_A)
    boxes = obstacles_to_arm(find_obstacles(without_targets(clouds[best], profile, config), (),
                                            config, SURVEY_OBSTACLES, robot=cal.robot, q=q,
                                            X_AC=X_AC), T)
    backings = plate_backings(clouds[best], profile, T)
    seen = beside_targets_grown(boxes.boxes, measured, T.camera_position_A())
    for backing in backings:
        seen = [behind_plate(box, backing) for box in seen]
    boxes = dataclasses.replace(boxes, boxes=tuple(seen) + backings
                                + behind_kote(measured, T.camera_position_A()))
    hidden = hidden_shinai_A(clouds[best], profile, targets_A, T, cal.robot, [q, CHUDAN_RAD],
                             X_AC)
    errors = {k: float(np.linalg.norm(v.position_A - target_centre_A(k, scenario.opponent)))
              * 1e3 for k, v in targets_A.items()}
    missed = [k for k in TARGET_KINDS if k not in targets_A]
    return SurveyStep(LookStep(targets_A, errors, float("nan"), missed), measured, boxes, frames,
                      hidden)


def without_targets(cloud: np.ndarray, profile, config: DetectorConfig | None = None
                    ) -> np.ndarray:
    """The cloud with the measured targets' points left out (NaN) and every other point
    grey: what is left of a target colour is a look-alike the detector turned down (a red
    box beside the men), an obstacle like any other (find_obstacles drops target colours).

    A target's points are those within its measured shape grown by TARGET_PAD_M (a
    cylinder's or box's ends by TARGET_END_PAD_M more: a kote's far end hides behind its
    tsuba; a box's section by its corners: its facing is not measured) that show the
    target's colour (``config``'s classes) or lie within TARGET_PAD_M of a point that
    does (its shaded rim). A part of another colour inside that grown shape is not the
    target's: the body beside a box dō (member 25: within the box's corner radius, and
    its dō strikes went into it) or the tsuba beyond a kote measured too long (member 2:
    33 mm long, measured 60).
    """
    config = config or DetectorConfig()
    out = np.array(cloud, dtype=float, copy=True)
    P = out[..., :3]
    colour = colour_classes(out[..., 3:], config)
    drop = np.zeros(P.shape[:2], bool)
    with np.errstate(invalid="ignore"):
        for kind, tp in profile.targets.items():
            d = P - np.asarray(tp.position_C, float)
            if tp.shape == "sphere":
                inside = np.linalg.norm(d, axis=-1) <= tp.radius_m + TARGET_PAD_M
            else:
                a = np.asarray(tp.axis_C, float) / np.linalg.norm(tp.axis_C)
                t = d @ a
                rho = np.linalg.norm(d - t[..., None] * a, axis=-1)
                r = tp.radius_m * (np.sqrt(2.0) if tp.shape == "box" else 1.0)
                inside = (rho <= r + TARGET_PAD_M) & (
                    np.abs(t) <= 0.5 * tp.length_m + TARGET_PAD_M + TARGET_END_PAD_M)
            if kind not in config.kinds:
                drop |= inside
                continue
            own = inside & (colour == config.kinds.index(kind) + 1)
            rest = inside & ~own
            if own.any() and rest.any():
                near = cKDTree(P[own]).query(P[rest], distance_upper_bound=TARGET_PAD_M)[0]
                rest[rest] = np.isfinite(near)
            drop |= own | (rest if own.any() else inside)
    out[drop, :3] = np.nan
    out[..., 3:] = GREY
    return out.astype(np.asarray(cloud).dtype)


def plate_backings(cloud: np.ndarray, profile, T) -> tuple:
    """The boxes (A) behind the arc of each cylinder the camera sees only an arc of (a
    curved-plate dō: perception/plate.py), as obstacles."""
    out = []
    for tp in profile.targets.values():
        if tp.shape != "cylinder" or not np.linalg.norm(tp.axis_C) > 0:
            continue
        box = plate_backing(cloud, tp.position_C, tp.axis_C, tp.radius_m, tp.length_m)
        if box is not None:
            out.append(box.mapped(T.M_AC, -T.M_AC @ T.t))
    return tuple(out)


def hidden_shinai_A(cloud, profile, targets_A: dict, T, robot, postures, X_AC
                    ) -> HiddenSticks | None:
    """The sticks (A) where the measured kote's shinai may be, unseen (perception/hidden.py):
    toward us as the opponent fitted to the targets faces, above the floor we stand on
    (W's z = 0: the fitted opponent's height is not its floor, the fit puts our model's
    targets where another team's are), clear of our arm at `postures` (the survey's,
    chudan). None without a measured kote's axis."""
    kote = profile.targets.get("kote")
    if kote is None or kote.shape == "sphere" or not np.linalg.norm(kote.axis_C) > 0:
        return None
    X_AW = scene.X_WA.inverse()
    toward_A = X_AW.rotation().matrix() @ fit_opponent(targets_A).X_WO().rotation().matrix()[:, 0]
    floor_A = (X_AW.translation(), X_AW.rotation().matrix()[:, 2])   # the floor we stand on
    sticks = hidden_shinai(cloud, kote_front_C(kote.position_C, kote.axis_C, kote.length_m),
                           T.M_CA @ toward_A, avoid=own_capsules_C(postures, robot, X_AC),
                           floor_C=(T.to_camera(floor_A[0]), T.M_CA @ floor_A[1]))
    return HiddenSticks(T.to_arm(sticks.starts).reshape(-1, 3),
                        T.to_arm(sticks.ends).reshape(-1, 3), sticks.radius_m, "A")


def behind_kote(targets, camera_A) -> tuple:
    """The box (A) that goes on behind the measured kote along its axis, away from the
    camera, KOTE_SHADOW_M deep and FOREARM_HALF_M wide either side of its axis: the
    forearm it is worn on, hidden behind it (and its points near the kote's far end
    left out as the kote's by `without_targets`), so that a kote strike keeps clear
    of it."""
    out = []
    for t in targets:
        if t.kind != "kote" or t.shape == "sphere":
            continue
        c = np.asarray(t.centre_A, float)
        a = np.asarray(t.axis_A, float) / np.linalg.norm(t.axis_A)
        if a @ (c - np.asarray(camera_A, float)) < 0:
            a = -a                                   # away from the camera
        x = np.cross([0.0, 1.0, 0.0], a) if abs(a[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], a)
        x /= np.linalg.norm(x)
        half_w = FOREARM_HALF_M
        centre = c + (0.5 * t.length_m + 0.5 * KOTE_SHADOW_M) * a
        out.append(ObstacleBox(centre, np.column_stack([x, np.cross(a, x), a]),
                               np.array([half_w, half_w, 0.5 * KOTE_SHADOW_M]), 0.0, 0))
    return tuple(out)


def beside_targets_grown(boxes, targets, camera_A=None) -> list:
    """The boxes, each within NEAR_TARGET_M of a measured target's surface grown by
    OCCLUDED_M: a part beside a target (the kote's tsuba and forearm) may go on hidden
    behind it, where the camera cannot see how far. With the camera's position
    `camera_A` only where the target may hide it (`grown_toward`); without, on every
    side."""
    out = []
    for box in boxes:
        near = [t for t in targets
                if float(box.distance(np.asarray(t.centre_A))) - max(t.radius_m, 0.5 * t.length_m)
                <= NEAR_TARGET_M]
        if near and camera_A is None:
            box = dataclasses.replace(box, half_extents=box.half_extents + OCCLUDED_M,
                                      margin_m=box.margin_m + OCCLUDED_M)
        elif near:
            box = grown_toward(box, OCCLUDED_M, camera_A, [t.centre_A for t in near])
        out.append(box)
    return out


def grown_toward(box: ObstacleBox, depth_m: float, camera_A, centres) -> ObstacleBox:
    """The box enclosing `box` and its copies moved depth_m away from the camera at
    camera_A (along the ray through its centre) and depth_m toward each of `centres`
    (across that ray): where a target beside it may hide it. Its sides facing the
    camera and away from the targets are seen, and stay (the survey's boxes grown on
    every side left no kote strike on 18 of 50 members that the true opponent allows)."""
    c = np.asarray(box.centre, float)
    ray = c - np.asarray(camera_A, float)
    ray /= np.linalg.norm(ray)
    shifts = [np.zeros(3), depth_m * ray]
    for centre in centres:
        d = np.asarray(centre, float) - c
        d -= (d @ ray) * ray
        n = float(np.linalg.norm(d))
        if n > 1e-9:
            shifts.append(depth_m * d / n)
    R = np.asarray(box.axes, float)
    local = np.array(shifts) @ R                 # the shifts along the box's axes
    lo, hi = local.min(axis=0), local.max(axis=0)
    return dataclasses.replace(box, centre=c + R @ (0.5 * (lo + hi)),
                               half_extents=box.half_extents + 0.5 * (hi - lo))


def measured_planner_options(options: PlannerOptions) -> PlannerOptions:
    """`options` for strikes at an opponent known only as measured: the follow-through's
    shinai may meet the target alone, not the parts beside it, and goes at most
    FOLLOW_THROUGH_OF_RADIUS of the target's radius into it (a shinai pressed on past a
    short kote slides off it into the tsuba or forearm beside it; the strikes land
    slower for it: the shorter follow-through leaves less room to stop from the contact
    speed)."""
    return dataclasses.replace(options, follow_through_meets="target",
                               max_penetration_of_radius=FOLLOW_THROUGH_OF_RADIUS,
                               survey_aim_m=SURVEY_AIM_M)


def measured_model(robot, survey: SurveyStep, camera_pose) -> PlanningModel:
    """The planning model of the measured opponent (see the module docstring)."""
    placement = fit_opponent(survey.look.targets_A)
    if not survey.targets:
        return PlanningModel(robot, opponent=placement, camera_pose=camera_pose)
    spec = measured_opponent(survey.targets, list(survey.obstacles.boxes), placement)
    return PlanningModel(robot, opponent=placement, camera_pose=camera_pose, opponent_spec=spec,
                         hidden_sticks=survey.hidden)
