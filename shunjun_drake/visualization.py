"""Meshcat pages that open on the bout: the camera framed on arm and opponent, saved whole.

Meshcat's default camera stands metres away, where our 1 m scene fills about
a twentieth of the view. `frame_scene` moves it close, looking at the space
between our shoulder and the opponent; the pose is a property of the scene
tree, so it is in `Meshcat.StaticHtml()` and every saved page opens framed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from shunjun_drake.atomic import write_text
from shunjun_drake.scene import MEN_RADIUS_M, OpponentPlacement, opponent_target_centres_O
from shunjun_drake.scene import X_WA as SCENE_X_WA

#: Meshcat's default perspective camera: the vertical field of view [deg].
MESHCAT_FOV_DEG = 75.0
#: Our stand's foot in W (the floor under its centre) [m].
STAND_FOOT_W = np.array([0.0, 0.0, 0.0])
#: The opponent's extent in its frame O: its foot and the top of its men [m].
OPPONENT_FOOT_O = np.array([0.0, 0.0, 0.0])
OPPONENT_TOP_O = opponent_target_centres_O()["men"] + [0.0, 0.0, MEN_RADIUS_M]
#: The farthest framed point lands this far out from the view's centre, as a
#: fraction of the half height (so the arm's parts around them stay in view).
FILL = 0.7
#: Where the camera looks from, relative to the framed point: our right side, a
#: little above (W: x toward the opponent, y left, z up). Seen from there our
#: arm is on the left, the opponent on the right, its men, kote and do in sight.
VIEW_DIRECTION_W = np.array([0.0, -1.0, 0.35])


def scene_view(*, X_WA=SCENE_X_WA, opponent: OpponentPlacement | None = None,
               points_W=None) -> tuple[np.ndarray, np.ndarray]:
    """(camera, target) in W that frame our shoulder at X_WA and the opponent [m].

    The target is the middle of the box around our stand's foot and shoulder,
    the opponent's foot and men, and any `points_W` (N x 3, e.g. calibration
    markers); the camera stands back along VIEW_DIRECTION_W until each of them
    is seen within FILL of the half height (and as far across, which a
    landscape view holds).
    """
    X_WO = (opponent or OpponentPlacement()).X_WO()
    points = [STAND_FOOT_W, np.asarray(X_WA.translation(), float), X_WO @ OPPONENT_FOOT_O,
              X_WO @ OPPONENT_TOP_O]
    if points_W is not None:
        points.extend(np.asarray(points_W, float).reshape(-1, 3))
    points = np.array(points)
    target = 0.5 * (points.min(axis=0) + points.max(axis=0))
    back = VIEW_DIRECTION_W / np.linalg.norm(VIEW_DIRECTION_W)  # from the target to the camera
    right = np.cross(-back, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, -back)
    rel = points - target
    off_axis = np.maximum(np.abs(rel @ right), np.abs(rel @ up))
    half = FILL * math.tan(math.radians(MESHCAT_FOV_DEG / 2))
    distance = float(np.max(rel @ back + off_axis / half))
    return target + distance * back, target


def frame_scene(meshcat, *, X_WA=SCENE_X_WA, opponent: OpponentPlacement | None = None,
                points_W=None) -> None:
    """Point `meshcat`'s camera at our arm (shoulder at X_WA), the opponent and any
    `points_W` (see scene_view)."""
    camera, target = scene_view(X_WA=X_WA, opponent=opponent, points_W=points_W)
    meshcat.SetCameraPose(camera, target)


def save_page(meshcat, path) -> Path:
    """Write `meshcat.StaticHtml()` to `path` whole."""
    return write_text(path, meshcat.StaticHtml())
