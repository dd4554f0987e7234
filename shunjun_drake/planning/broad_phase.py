"""The path check's broad phase: the pairs it watches and a cheap bound on each one's distance.

`PathPairs` lists, for one collision-filtered context, every pair of geometries
the path check must watch (each arm geometry against each static obstacle it may
not touch, and the arm's own unfiltered pairs, less the pairs the model proves
never near) and bounds each pair's distance at a posture from bounding volumes
(`kernels.pair_lower_bounds`): a pair whose bound is beyond the check's cap needs
no SceneGraph query. `box_half_extents` is the bounding box of a shape, which the
model uses for its arm geometries too.
"""

from __future__ import annotations

import copy

import numpy as np
from pydrake.geometry import Box, Cylinder, Sphere

from shunjun_drake.planning.kernels import pair_lower_bounds


class UnlistedPairError(Exception):
    """A pair of the arm's own geometries not in model.arm_self_entries() came up."""


def box_half_extents(shape) -> np.ndarray | None:
    """Half extents of a Box, or of the box enclosing a Cylinder or Sphere, in the
    shape's frame [m]; None for other shapes."""
    if isinstance(shape, Box):
        return 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
    if isinstance(shape, Cylinder):
        return np.array([shape.radius(), shape.radius(), 0.5 * shape.length()])
    if isinstance(shape, Sphere):
        return np.full(3, shape.radius())
    return None


class PathPairs:
    """Every pair of geometries the path check watches in one collision-filtered
    context -- each arm geometry against each static obstacle it may not touch, and
    the arm's own unfiltered pairs -- with its motion entry and a cheap lower bound on
    its distance at a posture: the arm geometry's bounding sphere against the
    obstacle's bounding box, or sphere against sphere (`kernels.pair_lower_bounds`).

    This is the check's broad phase: a pair whose bound is beyond the cap needs no
    SceneGraph query, the rest get one each (ComputeSignedDistancePairClosestPoints).
    """

    def __init__(self, model, target, self_keys):
        index, body, centre, radius = model.geometry_spheres()
        G = len(index)
        row = {k: i for i, k in enumerate(self_keys)}
        self._body = np.asarray(body, dtype=np.int64)
        self._centre, self._radius = np.asarray(centre, float), np.asarray(radius, float)
        ctx = model.plant_context(target)
        model.plant.SetPositions(ctx, 0.5 * (model.lower_true + model.upper_true))
        query = model.plant.get_geometry_query_input_port().Eval(ctx)
        inspector = query.inspector()
        arm = sorted(index, key=index.get)
        others = [g for g in model.geometry_names if g not in index]
        X_AW = model.X_WA.inverse()
        R_list, c_list, h_list = [], [], []
        for gid in others:
            half = box_half_extents(inspector.GetShape(gid))
            if half is None:           # a shape without a box: always queried
                half = np.full(3, np.inf)
            X = X_AW @ query.GetPoseInWorld(gid)
            R_list.append(X.rotation().matrix())
            c_list.append(X.translation())
            h_list.append(half)
        self.obstacles = others
        self._R_AH = np.array(R_list).reshape(-1, 3, 3)
        self._c_H = np.array(c_list).reshape(-1, 3)
        self._half = np.array(h_list).reshape(-1, 3)
        ids, cols, wg, wh, sa, sb = [], [], [], [], [], []
        safe = model.never_near_pairs()
        for g, ga in enumerate(arm):
            for h, gh in enumerate(others):
                if (not inspector.CollisionFiltered(ga, gh) and (ga, gh) not in safe
                        and (gh, ga) not in safe):
                    ids.append((ga, gh))
                    cols.append(g)
                    wg.append(g)
                    wh.append(h)
        for g, ga in enumerate(arm):
            for h in range(g + 1, G):
                if inspector.CollisionFiltered(ga, arm[h]):
                    continue
                lo, hi = (g, h) if body[g] <= body[h] else (h, g)
                if body[lo] == body[hi]:   # fixed to each other: any bound holds
                    col = lo
                else:                      # the higher body's geometry in the lower's frame
                    key = (int(body[lo]), hi)
                    if key not in row:
                        raise UnlistedPairError
                    col = G + row[key]
                ids.append((arm[lo], arm[hi]))
                cols.append(col)
                sa.append(lo)
                sb.append(hi)
        self.ids = ids
        self.cols = np.array(cols, dtype=np.int64)
        self._wg, self._wh = np.array(wg, dtype=np.int64), np.array(wh, dtype=np.int64)
        self._sa, self._sb = np.array(sa, dtype=np.int64), np.array(sb, dtype=np.int64)

    def moved(self, geometries, shift_A) -> PathPairs:
        """These pairs with the obstacles among `geometries` translated by shift_A [m] in
        A (the same pairs: the collision filter does not depend on the placement)."""
        new = copy.copy(self)
        rows = [h for h, g in enumerate(self.obstacles) if g in geometries]
        new._c_H = self._c_H.copy()
        new._c_H[rows] += np.asarray(shift_A, float)
        return new

    def with_obstacles(self, geometries) -> np.ndarray:
        """1.0 for each pair (in the order of `ids`) of an arm geometry with one of
        `geometries` (GeometryIds), else 0.0."""
        rows = np.array([g in geometries for g in self.obstacles], dtype=bool)
        out = np.zeros(len(self.ids))
        out[:len(self._wh)] = rows[self._wh] if len(self._wh) else 0.0
        return out

    def lower_bounds(self, p: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Each pair's distance lower bound [m] (in the order of `ids`) at a sample with
        kinematics p (6, 3), R (6, 3, 3); a positive bound holds, a pair that overlaps
        gets one <= 0."""
        return pair_lower_bounds(p, R, self._body, self._centre, self._radius, self._R_AH,
                                 self._c_H, self._half, self._wg, self._wh, self._sa, self._sb)


def path_pairs(model, target, self_keys) -> PathPairs:
    """The path check's pairs for target's context, built once and kept with the model."""
    key = (target, tuple(self_keys))
    if key not in model._path_pairs:
        model._path_pairs[key] = PathPairs(model, target, self_keys)
    return model._path_pairs[key]
