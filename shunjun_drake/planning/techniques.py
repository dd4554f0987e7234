"""What each technique asks of the strike posture, as data: where on the shinai, which
target, and the cones the shinai's direction and the contact normal must lie in.

Directions are in the arm frame A (x right, y down, z forward). The contact
normal n points from the target's centre to the shinai's axis, i.e. the side
of the target the shinai lands on ("from above" is n near -y). The shinai's
swing side is its -y body axis, so n is also the direction the wrist-pitch
swing comes from: the strike is a swing, not a push.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shunjun_drake.errors import ConfigError
from shunjun_drake.rules import TECHNIQUE_TARGET, TECHNIQUES

SIDES = ("front", "right", "left")


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


@dataclass(frozen=True)
class TechniqueSpec:
    """The geometric meaning of one technique from one side."""
    technique: str
    side: str
    target: str                      # the opponent's part it scores on
    contact: str                     # "valid_part" (anywhere on it) | "tip"
    normal_A: tuple                  # nominal contact normal, target -> shinai axis
    normal_cone_deg: float           # half-angle of the normal's cone
    axis_A: tuple                    # nominal shinai direction (wrist -> tip)
    axis_cone_deg: float             # half-angle of the axis cone
    # For cylinder targets: the normal must be this close to perpendicular to
    # the cylinder's axis [deg] (so the shinai lands on the side, not an end).
    perpendicular_tolerance_deg: float = 12.0
    # Thrusts (contact "tip"): directions inside the axis cone tried in turn, each
    # within thrust_cone_deg, so that the strike posture can be drawn back along
    # its own axis (the pull-back the thrust starts from). The target sits so close
    # to the shoulder that the free choice folds the arm against its limits with
    # no room behind the wrist, and the swing then sweeps the tip round the side.
    thrust_axes_A: tuple = ()
    thrust_cone_deg: float = 5.0


def _spec(technique, side, normal, ncone, axis, acone, contact="valid_part", thrusts=()):
    return TechniqueSpec(technique, side, TECHNIQUE_TARGET[technique], contact,
                         tuple(_unit(normal)), ncone, tuple(_unit(axis)), acone,
                         thrust_axes_A=tuple(tuple(_unit(t)) for t in thrusts))


#: (technique, side) -> spec. Men from above, do from the side (front-diagonal,
#: horizontal normal), kote from above or diagonally, tsuki along the thrust.
SPECS = {
    ("men", "front"): _spec("men", "front", (0, -1, -0.25), 35, (0, 0.15, 1), 35),
    ("do", "right"): _spec("do", "right", (1, 0, -1), 40, (0, 0.3, 1), 60),
    ("do", "left"): _spec("do", "left", (-1, 0, -1), 40, (0, 0.3, 1), 60),
    ("kote", "right"): _spec("kote", "right", (0.6, -1, 0), 35, (0, 0.3, 1), 60),
    ("kote", "front"): _spec("kote", "front", (0, -1, -0.2), 35, (0, 0.3, 1), 60),
    ("kote", "left"): _spec("kote", "left", (-0.6, -1, 0), 35, (0, 0.3, 1), 60),
    # Thrust directions, the most often feasible first (tilted down 24 deg and 11 deg
    # to a side, then the others inside the 40 deg cone).
    ("tsuki", "front"): _spec("tsuki", "front", (0, 0, -1), 90, (0, 0.1, 1), 40,
                              contact="tip",
                              thrusts=((-0.2, 0.45, 1), (0.2, 0.45, 1), (0, 0.45, 1),
                                       (-0.2, 0.3, 1), (0.2, 0.3, 1), (0.35, 0.1, 1),
                                       (-0.35, 0.1, 1))),
}


#: A thrust aimed at a target off the fixed directions' reach (another team's men, higher
#: or nearer): directions turned from the line shoulder -> target by (elevation up,
#: azimuth right) [deg], the most often feasible first (found on the opponent family).
AIMED_THRUST_TURNS_DEG = ((-20, -10), (-20, 10), (-10, 10), (-10, -10), (-20, 0), (10, -10),
                          (20, -10))
#: A fixed thrust direction farther than this from the line shoulder -> target is not
#: tried (it folds the arm away from the target) [deg].
FIXED_THRUST_REACH_DEG = 45.0


def thrust_axes(spec: TechniqueSpec, target_A) -> list[tuple]:
    """The thrust directions to try at target_A (A, m): the spec's fixed ones within
    FIXED_THRUST_REACH_DEG of the line from the shoulder (A's origin) to the target,
    then the line turned by AIMED_THRUST_TURNS_DEG. [] for a technique without thrusts."""
    if not spec.thrust_axes_A:
        return []
    d = _unit(target_A)
    axes = [a for a in spec.thrust_axes_A
            if np.degrees(np.arccos(np.clip(np.dot(a, d), -1, 1))) <= FIXED_THRUST_REACH_DEG]
    elevation = np.arctan2(-d[1], np.hypot(d[0], d[2]))
    azimuth = np.arctan2(d[0], d[2])
    for up, right in AIMED_THRUST_TURNS_DEG:
        e, a = elevation + np.radians(up), azimuth + np.radians(right)
        axes.append((float(np.cos(e) * np.sin(a)), float(-np.sin(e)),
                     float(np.cos(e) * np.cos(a))))
    return axes


def check_technique(technique) -> str:
    if technique not in TECHNIQUES:
        raise ConfigError(f"unknown technique {technique!r}; valid techniques are "
                          f"{list(TECHNIQUES)}")
    return technique


def sides_of(technique: str) -> list[str]:
    check_technique(technique)
    return [s for (t, s) in SPECS if t == technique]


def technique_spec(technique: str, side: str) -> TechniqueSpec:
    check_technique(technique)
    if (technique, side) not in SPECS:
        raise ConfigError(f"technique {technique!r} has no side {side!r}; valid sides for "
                          f"{technique} are {sides_of(technique)}")
    return SPECS[(technique, side)]
