"""The framing camera sees the whole scene; its pose is in the saved page; pages are saved whole.

(test_pages.py opens the pages themselves in a browser.)
"""

import base64
import math
import re

import numpy as np
from pydrake.geometry import Meshcat

from shunjun_drake import scene
from shunjun_drake.visualization import (
    FILL,
    MESHCAT_FOV_DEG,
    OPPONENT_TOP_O,
    frame_scene,
    save_page,
    scene_view,
)


def _seen_at(camera, target, points):
    """Each point's (across, up) in the view, as a fraction of the half height."""
    forward = (target - camera) / np.linalg.norm(target - camera)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = np.asarray(points) - camera
    depth = rel @ forward
    assert (depth > 0).all()  # in front of the camera
    half = math.tan(math.radians(MESHCAT_FOV_DEG / 2))
    return np.stack([rel @ right, rel @ up], axis=1) / depth[:, None] / half


def test_the_shoulder_and_the_opponent_are_in_view():
    opponent = scene.OpponentPlacement(distance_m=0.6, lateral_m=0.05)
    camera, target = scene_view(opponent=opponent)
    X_WO = opponent.X_WO()
    points = [scene.X_WA.translation(), X_WO.translation(), X_WO @ OPPONENT_TOP_O]
    seen = _seen_at(camera, target, points)
    assert np.abs(seen).max() <= FILL + 1e-9
    assert np.abs(seen).max() > 0.9 * FILL  # and as near as that allows
    assert camera[1] < target[1]  # from our right side


def test_extra_points_widen_the_view():
    markers_W = np.array([[0.1, 0.4, 0.7], [0.6, -0.2, 0.2]])
    camera, target = scene_view(points_W=markers_W)
    assert np.abs(_seen_at(camera, target, markers_W)).max() <= FILL + 1e-9
    scene_camera, scene_target = scene_view()
    assert np.linalg.norm(camera - target) > np.linalg.norm(scene_camera - scene_target)


def _commands(html: str) -> list[bytes]:
    """The msgpack commands a StaticHtml page replays."""
    return [base64.b64decode(m) for m in
            re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)]


def test_the_camera_pose_is_in_the_saved_page(tmp_path):
    meshcat = Meshcat()
    frame_scene(meshcat)
    path = save_page(meshcat, tmp_path / "page.html")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["page.html"]  # no temporary left
    commands = _commands(path.read_text())
    assert any(b"set_target" in c for c in commands)
    assert any(b"/Cameras/default/rotated/<object>" in c and b"position" in c for c in commands)
