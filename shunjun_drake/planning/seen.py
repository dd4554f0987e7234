"""The swing against the obstacles the camera saw (shunjun_drake.geometry boxes in A).

The SceneGraph check (collision.py) keeps the swing clear of the planning model's
geometry; the opponent's non-target parts in it are the shipped opponent model,
placed by fitting its targets to the detected ones: right for our own opponent,
wrong for another team's. When the detector's ``ObstacleSet`` is at hand the
planner also checks the swing against it (`check_seen_obstacles`), one of two ways
(PlannerOptions.seen_obstacles):

* "add": the boxes the fitted model explains (`unexplained_boxes`) are left to the
  model's own, exact geometry; the others -- a part our model lacks, an extra pole
  -- are checked as boxes. Safe whatever the camera misses (a part hidden behind a
  target stays in the model), and as tight as the model where the model is right.
* "replace": every box is checked and the model's opponent parts are not (they are
  the fallback for frames without a set): for an opponent unlike ours, whose parts
  are not where our model puts them. Boxes carry the camera's margins, so swings
  that pass within a millimetre of our own opponent's parts (its kote and do
  strikes) are refused.

Every arm geometry is enclosed in a capsule (a cylinder's own axis and radius; a
box's long axis and the radius of its cross-section's corners), sampled every
``POINT_SPACING_M``; at every ``CHECK_DT_S`` of the swing each sample point's
distance from each box, less half the spacing, the capsule's radius and half the
farthest any sample point moves in the neighbouring steps (the chord to the nearer
sample), must stay at least the clearance. A bounding
sphere test per box and capsule leaves the far pairs out first.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.geometry import Cylinder

from shunjun_drake import scene
from shunjun_drake.geometry import ObstacleSet
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.collision import PathCollisionError
from shunjun_drake.planning.model import BOUND_PADDING_M
from shunjun_drake.planning.opponent_path import OpponentPath
from shunjun_drake.planning.spline import sample_times

#: Spacing of the swing's samples [s].
CHECK_DT_S = 5e-4
#: Spacing of the points along each arm capsule's axis [m].
POINT_SPACING_M = 0.004
#: A seen box is the model's when its corners are within this of the model's opponent [m].
EXPLAINED_M = 0.025
#: Distances beyond this are not looked at (the closest reported is at most this) [m].
REPORT_CAP_M = 0.05


def arm_capsules(model):
    """(points (P, 3) in their bodies' frames, body of each (P,), radius of each (P,),
    geometry index of each (P,)): the sampled axes of the capsules enclosing the arm's
    geometries (geometry_boxes), each radius grown by half the spacing."""
    cached = getattr(model, "_seen_capsules", None)
    if cached is not None:
        return cached
    centre, rot, half = model.geometry_boxes()
    index, body = model.geometry_spheres()[:2]
    inspector = model.scene_graph.model_inspector()
    shapes = [inspector.GetShape(g) for g in sorted(index, key=index.get)]
    pts, bodies, radii, geometry = [], [], [], []
    for g in range(len(centre)):
        if isinstance(shapes[g], Cylinder):    # its own axis and radius
            k = 2
            radius = shapes[g].radius() + BOUND_PADDING_M
        else:                                  # the box's long axis, its cross-section
            k = int(np.argmax(half[g]))
            radius = float(np.hypot(*half[g][[i for i in range(3) if i != k]]))
        axis = rot[g][:, k]
        n = int(np.ceil(2 * half[g][k] / POINT_SPACING_M)) + 1
        s = np.linspace(-half[g][k], half[g][k], n)
        pts.append(centre[g] + s[:, None] * axis)
        bodies.append(np.full(n, body[g]))
        radii.append(np.full(n, radius + 0.5 * POINT_SPACING_M))
        geometry.append(np.full(n, g))
    model._seen_capsules = tuple(np.concatenate(a) for a in (pts, bodies, radii, geometry))
    return model._seen_capsules


def swept_points(model, traj, dt_s: float, opponent_path: OpponentPath | None = None,
                 stride: int = 1):
    """(times (N,), points (N, P, 3)): every ``stride``-th sample point of the arm's
    capsules (arm_capsules) in A at every dt_s of traj (true angles); with
    `opponent_path`, in the opponent's frame (less its translation then)."""
    t = sample_times(traj, dt_s)
    q = traj.vector_values(t).T
    p, R = forward_kinematics(q, model.robot.link_lengths_m)
    local, body = (a[::stride] for a in arm_capsules(model)[:2])
    X = p[:, body] + np.einsum("npij,pj->npi", R[:, body + 1], local)
    if opponent_path is not None:
        X = X - opponent_path.at(t)[:, None, :]
    return t, X


def sample_slack(X: np.ndarray) -> np.ndarray:
    """(N, P): half the farther each of the swept points X (N, P, 3) moves to its
    neighbouring sample, before or after [m]: how much a point's radius grows so that
    what the swing passes between samples is met too."""
    step = np.linalg.norm(np.diff(X, axis=0), axis=2)                       # (N-1, P)
    zero = np.zeros((1, X.shape[1]))
    return 0.5 * np.maximum(np.vstack([step, zero]), np.vstack([zero, step]))


def unexplained_boxes(model, obstacles: ObstacleSet) -> tuple:
    """The seen boxes the planning model's fitted opponent does not explain.

    A box is explained when every corner of it, less its margin, lies within
    ``EXPLAINED_M`` of the model's opponent (its parts and targets): the camera saw
    a part the model has, and the model's own geometry, exact where the fit is,
    stands for it. The rest (an extra pole, a part our model lacks) the swing must
    keep clear of as boxes. Without an opponent in the model every box is unexplained.
    """
    if model.opponent is None or not obstacles.boxes:
        return tuple(obstacles.boxes)
    opponent = {gid for gid, (name, _) in model.geometry_names.items()
                if name == scene.OPPONENT_MODEL_NAME}
    ctx = model.plant_context(None)
    model.plant.SetPositions(ctx, 0.5 * (model.lower_true + model.upper_true))
    query = model.plant.get_geometry_query_input_port().Eval(ctx)
    out = []
    for box in obstacles.boxes:
        core = dataclasses.replace(box, half_extents=np.maximum(box.half_extents - box.margin_m,
                                                                0.0))
        corners_W = core.corners() @ model.X_WA.rotation().matrix().T + model.X_WA.translation()
        near = [any(d.id_G in opponent for d in query.ComputeSignedDistanceToPoint(
            p, EXPLAINED_M)) for p in corners_W]
        if not all(near):
            out.append(box)
    return tuple(out)


def check_seen_obstacles(model, traj, obstacles: ObstacleSet, *,
                         clearance_m: float, dt_s: float = CHECK_DT_S,
                         opponent_path: OpponentPath | None = None) -> float:
    """The closest the swing traj (true angles) comes to a seen box [m] (at most
    REPORT_CAP_M);
    raises PathCollisionError when nearer than clearance_m.

    ``obstacles`` must be in the arm frame A (CameraToArm's ``obstacles_A``).
    `opponent_path`: the boxes (the opponent's) move with it over traj's times: each
    sample is judged in the opponent's frame (the arm's points less its translation).
    """
    if obstacles.frame != "A":
        raise ValueError(f"obstacles are in frame {obstacles.frame!r}; the planner needs them "
                         f"in the arm frame A (map them with the calibration: CameraToArm)")
    if not obstacles.boxes:
        return REPORT_CAP_M
    t, X = swept_points(model, traj, dt_s, opponent_path)
    local, body, radius, geometry = arm_capsules(model)
    slack = sample_slack(X).max(axis=1)                 # the farthest point's, per sample
    closest = REPORT_CAP_M
    groups = [np.flatnonzero(geometry == g) for g in range(int(geometry.max()) + 1)]
    for k, box in enumerate(obstacles.boxes):
        box_radius = float(np.linalg.norm(box.half_extents))
        for members in groups:
            # Broad phase: the samples where the capsule's bounding sphere comes near the
            # box's.
            Xg = X[:, members]
            mid = 0.5 * (Xg[:, 0] + Xg[:, -1])
            reach = 0.5 * float(np.linalg.norm(local[members[-1]] - local[members[0]]))
            gap = (np.linalg.norm(mid - box.centre, axis=1) - reach - radius[members[0]]
                   - box_radius - slack)
            near = np.flatnonzero(gap < max(clearance_m, closest))
            if not len(near):
                continue
            d = box.distance(Xg[near]) - radius[members][None, :] - slack[near, None]
            n, j = np.unravel_index(int(np.argmin(d)), d.shape)
            closest = min(closest, float(d[n, j]))
            if d[n, j] < clearance_m:
                index = model.geometry_spheres()[0]
                where = model.pair_names([sorted(index, key=index.get)[int(geometry[members[j]])]])[0]
                raise PathCollisionError(
                    f"the swing brings {where} within {max(d[n, j], 0.0) * 1e3:.1f} mm of "
                    f"seen obstacle {k} (a box of {box.point_count} points, "
                    f"{box.margin_m * 1e3:.0f} mm margin, centre "
                    f"{np.round(box.centre, 3).tolist()} m in A) at t = {t[near[n]]:.3f} s "
                    f"(clearance {clearance_m * 1e3:.1f} mm); refused")
    return closest

