"""The opponent as measured: a model made of what the camera saw, for the planner.

Another team's robot is not our shipped opponent: its targets have their own sizes
and shapes, and its shinai, tsuba, arm and body stand wherever they stand. At the
start of a bout the camera surveys it (app/bout_survey.py); ``measured_opponent``
turns that survey -- each target's measured shape, size, centre and axis, and the
non-target clusters as boxes (shunjun_drake.geometry.ObstacleBox, their
uncertainty margin included), all in the arm frame A -- into an
:class:`~shunjun_drake.scene.family.OpponentSpec` in the frame O of a placement
(the one `fit_opponent` found), with the shipped model's naming contract: model
``opponent``, valid targets ``men``, ``kote``, ``do``, every other geometry
(``seen_<k>``) an obstacle. Each target is also an obstacle for the strikes at the
others, ``UNSTRUCK_MARGIN_M`` bigger on every side (``<kind>_margin``, `margin_part`):
the seen boxes carry their uncertainty margin, and a target is measured no better (a
box's square section is fitted to the fitted placement's yaw, not its own facing:
member 3's dō stood 7 mm out of its measured box at the corners, and a men strike's
tsuba met it). The planning model built on it (planning/model.py
``PlanningModel(opponent_spec=...)``) aims at the measured surfaces and keeps
clear of the seen parts. A target the survey did not see comes from the shipped
model at that placement (the fallback), so every target has its geometry.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix

from shunjun_drake.geometry import ObstacleBox
from shunjun_drake.rules import TARGET_KINDS
from shunjun_drake.scene.family import OpponentSpec, TargetSpec, opponent_member
from shunjun_drake.scene.opponent import OpponentPlacement
from shunjun_drake.scene.parts import Part
from shunjun_drake.scene.placement import X_WA

#: Colour of the seen parts in a model's visual (grey-green: measured, not designed).
SEEN_RGBA = (0.45, 0.55, 0.45, 0.5)
#: The thinnest a seen box is made [m] (a flat patch still has a back).
MIN_HALF_M = 0.002
#: A measured target, as an obstacle of a strike at another target, is this much bigger
#: on every side [m] (its size, centre and a box's facing are measured to a few mm).
UNSTRUCK_MARGIN_M = 0.008
#: The suffix of a target's obstacle twin (`margin_part`).
MARGIN_SUFFIX = "_margin"


def margin_part(part: Part, margin_m: float = UNSTRUCK_MARGIN_M) -> Part:
    """Target `part`'s obstacle twin ``<name>_margin``: the same pose, `margin_m` bigger on
    every side (a sphere's and cylinder's radius, a cylinder's and box's length and sides),
    no visual (the planning model lets the arm through it in that target's contexts)."""
    if part.kind == "sphere":
        size = (part.size[0] + margin_m,)
    elif part.kind == "cylinder":
        size = (part.size[0] + margin_m, part.size[1] + 2 * margin_m)
    else:
        size = tuple(float(v) + 2 * margin_m for v in part.size)
    return dataclasses.replace(part, name=part.name + MARGIN_SUFFIX, size=size, visual=False,
                               mass_kg=0.0)


@dataclass(frozen=True)
class MeasuredTarget:
    """One target as the survey measured it, in the arm frame A [m]."""
    kind: str               # men | kote | do
    shape: str              # sphere | cylinder | box (a curved plate fits as a cylinder)
    radius_m: float         # a box's half width
    length_m: float         # along the axis (sphere: 0)
    centre_A: tuple
    axis_A: tuple = (0.0, 0.0, 1.0)


def _rpy_of(R: np.ndarray) -> tuple:
    return tuple(float(v) for v in RollPitchYaw(RotationMatrix(R)).vector())


def _frame_with_z(axis: np.ndarray) -> np.ndarray:
    """A rotation whose z column is the unit `axis`."""
    z = axis / np.linalg.norm(axis)
    x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def measured_opponent(targets: list[MeasuredTarget], boxes: list[ObstacleBox],
                      placement: OpponentPlacement) -> OpponentSpec:
    """The OpponentSpec (in O of `placement`) of the measured targets and seen boxes (A).

    Every measured target becomes its valid geometry (a sphere, or a cylinder or box
    along its axis, of the measured size), and its obstacle twin (`margin_part`); each
    box an obstacle part ``seen_<k>``. A kind not measured falls back to the shipped
    model's target at `placement`.
    """
    X_OA = placement.X_WO().inverse() @ X_WA
    R_OA = X_OA.rotation().matrix()
    parts, specs = [], []
    measured = {t.kind: t for t in targets}
    shipped = opponent_member(0)
    for kind in TARGET_KINDS:
        t = measured.get(kind)
        if t is None:
            specs.append(shipped.target(kind))
            parts.append(next(p for p in shipped.parts if p.name == kind))
            continue
        c_O = tuple(float(v) for v in X_OA @ np.asarray(t.centre_A, float))
        axis_O = R_OA @ (np.asarray(t.axis_A, float) / np.linalg.norm(t.axis_A))
        if t.shape == "sphere":
            parts.append(Part(kind, "sphere", (t.radius_m,), c_O))
        elif t.shape == "box":
            R = _frame_with_z(axis_O)
            parts.append(Part(kind, "box", (2 * t.radius_m, 2 * t.radius_m, t.length_m), c_O,
                              _rpy_of(R)))
        else:
            parts.append(Part(kind, "cylinder", (t.radius_m, t.length_m), c_O,
                              _rpy_of(_frame_with_z(axis_O))))
        specs.append(TargetSpec(kind, t.shape, t.radius_m, t.length_m, c_O,
                                tuple(float(v) for v in axis_O)))
    parts += [margin_part(p) for p in parts if p.name in TARGET_KINDS]
    for k, box in enumerate(boxes):
        c_O = tuple(float(v) for v in X_OA @ np.asarray(box.centre, float))
        R = R_OA @ np.asarray(box.axes, float)
        if np.linalg.det(R) < 0:
            R = R.copy()
            R[:, 2] = -R[:, 2]
        size = tuple(float(2 * max(h, MIN_HALF_M)) for h in box.half_extents)
        parts.append(Part(f"seen_{k}", "box", size, c_O, _rpy_of(R), rgba=SEEN_RGBA))
    return OpponentSpec(placement.member, tuple(specs), tuple(parts))

