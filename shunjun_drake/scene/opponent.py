"""The opponent robot: where it stands, its parts and its three targets (men, kote, do).

Frame O: origin on the floor at the opponent's centre, x toward us, z up. It
stands `distance_m` (the rules' 50 cm) from our stand's centre, facing us.
"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from shunjun_drake.config import spec
from shunjun_drake.rules import TARGET_KINDS
from shunjun_drake.scene.parts import GREY, SHINAI_WHITE, Part


@dataclass
class OpponentPlacement:
    """Where the opponent stands, relative to our stand's centre.

    The ranges keep the opponent where the arm (about 0.58 m of reach) can face
    it: 0.1 to 2 m away, within +-0.5 m to a side and in height, turned at most
    90 deg (beyond that it shows us its back). `member` names the robot
    (scene/family.py: 0 is ours, any other seed another team's).
    """
    # Distance from our stand's centre to the opponent's centre along x [m]
    # (the rules: 50 cm between the robots).
    distance_m: float = field(default=0.50, metadata=spec(
        0.1, 2.0, "m", note="the rules put the robots 0.5 m apart"))
    # Sideways offset, + to our left [m].
    lateral_m: float = field(default=0.0, metadata=spec(-0.5, 0.5, "m"))
    # Height offset of the whole opponent [m].
    height_m: float = field(default=0.0, metadata=spec(-0.5, 0.5, "m"))
    # Turn about the vertical, 0 = facing us [deg].
    yaw_deg: float = field(default=0.0, metadata=spec(-90, 90, "deg"))
    # Which robot stands there: a member of the opponent family (scene/family.py);
    # 0 is the shipped opponent (models/opponent.sdf).
    member: int = field(default=0, metadata=spec(0, 2**31 - 1))

    def X_WO(self) -> RigidTransform:
        """Opponent frame O (x toward us, z up) in W."""
        return RigidTransform(RollPitchYaw(0, 0, math.pi + math.radians(self.yaw_deg)),
                              [self.distance_m, self.lateral_m, self.height_m])


OPPONENT_MODEL_NAME = "opponent"
#: The opponent's geometries that are not targets.
OPPONENT_OBSTACLES = ("body", "neck", "post", "base", "forearm", "shinai", "tsuba")
#: The targets' colours (the rules': men red, kote yellow, do blue).
TARGET_RGBA = {"men": (0.85, 0.08, 0.08, 1.0), "kote": (0.95, 0.82, 0.08, 1.0),
               "do": (0.08, 0.22, 0.85, 1.0)}
#: Friction of the targets' padding (an estimate, as the shinai's).
TARGET_FRICTION = 0.3


def _along(d) -> tuple:
    """rpy that turns a shape's z axis onto direction d."""
    R = RotationMatrix.MakeFromOneVector(np.asarray(d, float), 2)
    return tuple(RollPitchYaw(R).vector())


#: The shipped opponent's targets, the one place their sizes are written [m]:
#: men a sphere, kote and do cylinders (kote across the forearm, do upright).
MEN_RADIUS_M = 0.045
KOTE_RADIUS_M = 0.022
KOTE_LENGTH_M = 0.06
DO_RADIUS_M = 0.04
DO_LENGTH_M = 0.12

#: Opponent's own shinai: from its kote forward (toward us), to its right and down.
_OPP_SHINAI_DIR = np.array([0.844, -0.298, -0.447]) / np.linalg.norm([0.844, -0.298, -0.447])
_OPP_KOTE = np.array([0.13, -0.09, 0.24])


def opponent_parts() -> list[Part]:
    """The opponent in its frame O (origin on the floor at its centre, x toward us, z up)."""
    d = _OPP_SHINAI_DIR
    tsuba_c = _OPP_KOTE + 0.065 * d
    shinai_len = 0.22
    shinai_c = tsuba_c + (0.005 + shinai_len / 2) * d
    return [
        Part("base", "box", (0.20, 0.20, 0.012), (0, 0, 0.006), rgba=(0.35, 0.35, 0.37, 1),
             mass_kg=1.0),
        Part("post", "cylinder", (0.03, 0.09), (0, 0, 0.057), rgba=GREY, mass_kg=0.2),
        Part("body", "box", (0.10, 0.14, 0.20), (0, 0, 0.20), rgba=GREY, mass_kg=0.8),
        Part("neck", "cylinder", (0.02, 0.05), (0.01, 0, 0.325), rgba=GREY, mass_kg=0.05),
        Part("men", "sphere", (MEN_RADIUS_M,), (0.035, 0, 0.38), rgba=TARGET_RGBA["men"],
             mass_kg=0.1, friction=TARGET_FRICTION),
        Part("do", "cylinder", (DO_RADIUS_M, DO_LENGTH_M), (0.085, 0, 0.20), rgba=TARGET_RGBA["do"],
             mass_kg=0.1, friction=TARGET_FRICTION),
        Part("forearm", "box", (0.11, 0.025, 0.025), (0.045, -0.09, 0.24), rgba=GREY,
             mass_kg=0.1),
        Part("kote", "cylinder", (KOTE_RADIUS_M, KOTE_LENGTH_M), tuple(_OPP_KOTE), (0, math.pi / 2, 0),
             rgba=TARGET_RGBA["kote"], mass_kg=0.05, friction=TARGET_FRICTION),
        Part("tsuba", "cylinder", (0.035, 0.006), tuple(tsuba_c), _along(d),
             rgba=(0.1, 0.1, 0.1, 1), mass_kg=0.02),
        Part("shinai", "cylinder", (0.011, shinai_len), tuple(shinai_c), _along(d),
             rgba=SHINAI_WHITE, mass_kg=0.06),
    ]


def opponent_target_centres_O() -> dict[str, np.ndarray]:
    """True centres of the valid targets in O [m] (ground truth for perception)."""
    return {p.name: np.array(p.xyz) for p in opponent_parts() if p.name in TARGET_KINDS}
