"""Distractors: visual-only look-alike shapes registered in the SceneGraph for the sim camera."""

import numpy as np
from pydrake.geometry import (
    Box,
    Cylinder,
    GeometryInstance,
    MakePhongIllustrationProperties,
    PerceptionProperties,
    Rgba,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw

from shunjun_drake.camera.config import Distractor


def _shape(kind: str, size):
    if kind == "box":
        return Box(*size)
    if kind == "sphere":
        return Sphere(size[0])
    return Cylinder(size[0], size[1])


def add_distractors(scene_graph, distractors: list[Distractor], X_WO: RigidTransform) -> list:
    """Register visual-only shapes in the SceneGraph (perception + illustration roles)."""
    if not distractors:
        return []
    source = scene_graph.RegisterSource("shunjun_distractors")
    ids = []
    for d in distractors:
        X_FG = RigidTransform(RollPitchYaw(np.radians(d.rpy_deg)), d.xyz_m)
        X_WG = X_WO @ X_FG if d.frame == "O" else X_FG
        gid = scene_graph.RegisterAnchoredGeometry(
            source, GeometryInstance(X_WG, _shape(d.kind, d.size), d.name))
        perception = PerceptionProperties()
        perception.AddProperty("phong", "diffuse", Rgba(*d.rgba))
        scene_graph.AssignRole(source, gid, perception)
        scene_graph.AssignRole(source, gid, MakePhongIllustrationProperties(d.rgba))
        ids.append(gid)
    return ids
