"""Obstacles from the camera: everything in the crop that is neither a target nor our own arm,
as oriented boxes in C with an uncertainty margin.

API: ``find_obstacles(cloud, targets, config=None, obstacle_config=None, *, robot=None,
q=None, X_AC=None) -> ObstacleSet`` (pure; shunjun_drake.geometry's plain types, so the
planner needs nothing of perception to use them).

The steps:

1. **Candidates**: the crop of detect_targets (distance range, workspace box), less
   the pixels of a target colour, less our own arm (the self-removal capsules,
   when ``robot``, ``q`` and ``X_AC`` are given), less the points within
   ``target_pad_m`` of a detected target's fitted shape (its shaded rim). A
   cluster (step 2) mostly within ``self_adjacent_m`` of the capsules is what they
   left of our arm, and dropped.
2. **Clusters**: region growing over the pixel grid on distance alone (neighbours
   closer than the detector's ``distance_threshold_m``; colour does not part
   the opponent's grey body from its black tsuba: one body is one obstacle).
3. **Boxes**: per cluster the principal axes of its points; the box along them
   encloses the points and their copies pushed ``behind_m`` farther along their
   viewing rays (the camera sees front surfaces; the part goes on behind them).
   A cluster whose box is mostly empty (an L of the body and something in front of
   it) is split where the two halves' boxes have the least volume, recursively
   (``max_splits`` deep, while a split saves ``min_split_gain`` of the volume).
4. **Margin**: each box grows by ``margin_m`` plus ``noise_sigmas`` times the
   depth noise at its distance (sigma = floor + quadratic z^2, the ToF model's
   figures) plus a pixel's width there (``pixel_pitch_rad``: the outline's
   uncertainty).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform

from shunjun_drake.config import check, spec
from shunjun_drake.geometry import ObstacleBox, ObstacleSet
from shunjun_drake.perception.config import DetectorConfig
from shunjun_drake.perception.segmentation import (
    check_cloud,
    crop_classify,
    grow_regions,
    robot_capsules_C,
    self_mask,
)

#: The largest colour distance in 0-255 RGB units: region growing on distance alone.
_ANY_COLOUR = 442.0
#: Candidate split positions per axis (quantiles of the points along it).
_SPLIT_CANDIDATES = 15
#: Turns of a box about its least principal axis tried for the tightest fit [deg].
_TURN_STEP_DEG = 3.0


@dataclass
class ObstacleConfig:
    """Parameters of find_obstacles (SI units)."""
    # Fewest points a cluster (and each half of a split) needs to be an obstacle.
    min_points: int = field(default=20, metadata=spec(1, 10**7))
    # Fixed part of the margin every box grows by [m].
    margin_m: float = field(default=0.002, metadata=spec(0, 0.5, "m"))
    # Depth noise: sigma = floor + quadratic * z^2 [m] (the simulated ToF camera's);
    # the margin adds noise_sigmas of it.
    depth_noise_floor_m: float = field(default=0.001, metadata=spec(0, 0.1, "m"))
    depth_noise_quadratic_m_per_m2: float = field(default=0.003, metadata=spec(0, 0.1, "m/m^2"))
    noise_sigmas: float = field(default=1.0, metadata=spec(0, 20))
    # Angle a pixel spans [rad] (320 px over 74 deg: 0.004); the margin adds its width.
    pixel_pitch_rad: float = field(default=0.004, metadata=spec(0, 0.1, "rad"))
    # How far a part goes on behind the surface the camera sees [m].
    behind_m: float = field(default=0.01, metadata=spec(0, 1, "m"))
    # Points within this of a detected target's fitted shape belong to it [m].
    target_pad_m: float = field(default=0.01, metadata=spec(0, 0.5, "m"))
    # A cluster mostly within this of the self-removal capsules is what they left of our
    # own arm (cables, a servo horn), not an obstacle [m].
    self_adjacent_m: float = field(default=0.02, metadata=spec(0, 0.5, "m"))
    # Fraction of the points left out at each end of each axis (flying pixels).
    trim_fraction: float = field(default=0.01, metadata=spec(0, 0.2))
    # Split a box at most this many times deep, while a split saves this fraction
    # of its volume.
    max_splits: int = field(default=3, metadata=spec(0, 8))
    min_split_gain: float = field(default=0.35, metadata=spec(0, 1))

    def validate(self, source: str = "ObstacleConfig") -> ObstacleConfig:
        """Self, or ConfigError naming ``source`` and the first bad field."""
        return check(self, source, fix="Fix that value in the obstacle config.")


def find_obstacles(cloud, targets=(), config: DetectorConfig | None = None,
                   obstacle_config: ObstacleConfig | None = None, *, robot=None, q=None,
                   X_AC: RigidTransform | None = None, time_s: float = math.nan) -> ObstacleSet:
    """The non-target clusters of an organized cloud (H, W, 6) in C as boxes (see the module
    docstring); ``targets`` are detect_targets' answer for the same frame.

    Raises:
        PerceptionError: the cloud is not an (H, W, 6) numeric array.
    """
    cfg = config or DetectorConfig()
    ocfg = obstacle_config or ObstacleConfig()
    cloud = check_cloud(cloud)
    W = cloud.shape[1]
    idx, cls = crop_classify(cloud, dataclasses.replace(cfg, join_same_hsv_class=False))
    keep = cls == 0
    idx = idx[keep]
    pts = cloud.reshape(-1, 6)[idx]
    xyz = pts[:, :3].astype(float)
    drop = np.zeros(len(idx), bool)
    seg = None
    if robot is not None and q is not None and X_AC is not None and len(idx):
        q = np.asarray(q, float)
        if q.shape == (5,) and np.all(np.isfinite(q)):
            seg, radii = robot_capsules_C(q, robot, X_AC, cfg)
            seg = seg.astype(np.float32)
            drop |= self_mask(pts[:, :3], seg, radii)
    for t in targets:
        drop |= _near_target(xyz, t, cfg, ocfg.target_pad_m)
    idx, pts, xyz = idx[~drop], pts[~drop], xyz[~drop]
    geometric = dataclasses.replace(cfg, point_color_threshold=_ANY_COLOUR,
                                    region_color_threshold=_ANY_COLOUR,
                                    min_cluster_size=ocfg.min_points)
    labels, n = grow_regions(idx, pts, None, W, geometric)
    # Points just outside the self-removal capsules: what is left of our own arm.
    ours = (self_mask(pts[:, :3], seg, radii + ocfg.self_adjacent_m) if seg is not None
            else np.zeros(len(idx), bool))
    boxes, own = [], 0
    for r in range(n):
        member = labels == r
        if ours[member].mean() > 0.5:
            own += 1
            continue
        boxes.extend(_fit_boxes(xyz[member], ocfg, ocfg.max_splits))
    return ObstacleSet(tuple(boxes), "C", time_s, True,
                       {"candidate_points": int(len(idx)), "clusters": int(n),
                        "own_arm_clusters": own})


def _near_target(P: np.ndarray, target, cfg: DetectorConfig, pad: float) -> np.ndarray:
    """(N,) bool: points within pad of the target's fitted shape (sphere or capped cylinder)."""
    kc = cfg.kind_config.get(target.kind)
    if kc is None or not len(P):
        return np.zeros(len(P), bool)
    radius = kc.radius_m
    if math.isfinite(getattr(target, "radius_m", math.nan)):
        radius = max(radius, target.radius_m)
    d = P - np.asarray(target.position_C, float)
    axis = getattr(target, "axis_C", None)
    if kc.shape != "cylinder" or axis is None:
        return np.linalg.norm(d, axis=1) <= radius + pad
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    t = d @ a
    rho = np.linalg.norm(d - np.outer(t, a), axis=1)
    return (rho <= radius + pad) & (np.abs(t) <= 0.5 * kc.length_m + pad)


def _fit_boxes(P: np.ndarray, ocfg: ObstacleConfig, splits_left: int) -> list[ObstacleBox]:
    """Boxes enclosing the points P (N, 3) in C, split while a split saves volume."""
    if len(P) < ocfg.min_points:
        return []
    centroid = P.mean(axis=0)
    axes = _box_axes(P - centroid)
    local = (P - centroid) @ axes
    if splits_left > 0 and len(P) >= 2 * ocfg.min_points:
        halves = _best_split(local, ocfg)
        if halves is not None:
            return [b for part in halves for b in _fit_boxes(P[part], ocfg, splits_left - 1)]
    rays = P / np.linalg.norm(P, axis=1, keepdims=True)
    behind = ((P + ocfg.behind_m * rays) - centroid) @ axes
    both = np.concatenate([local, behind])
    k = ocfg.trim_fraction
    lo, hi = np.quantile(both, [k, 1 - k], axis=0) if k > 0 else (both.min(0), both.max(0))
    z = float(np.linalg.norm(centroid))
    sigma = ocfg.depth_noise_floor_m + ocfg.depth_noise_quadratic_m_per_m2 * z * z
    margin = ocfg.margin_m + ocfg.noise_sigmas * sigma + ocfg.pixel_pitch_rad * z
    centre = centroid + axes @ (0.5 * (lo + hi))
    return [ObstacleBox(centre, axes, 0.5 * (hi - lo) + margin, margin, len(P))]


def _box_axes(D: np.ndarray) -> np.ndarray:
    """Axes (3, 3, columns) of a tight box of the points D (N, 3) about their mean: the
    least principal axis (a surface's normal), and about it the turn whose rectangle
    round the points has the least area (principal axes alone turn at random when a
    face's two spreads are alike, or a hole makes them so)."""
    axes = np.linalg.eigh(np.cov(D.T))[1][:, ::-1].copy()
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    uv = D @ axes[:, :2]
    turns = np.radians(np.arange(0.0, 90.0, _TURN_STEP_DEG))
    c, s = np.cos(turns), np.sin(turns)
    a = uv[:, :1] * c + uv[:, 1:] * s            # (N, turns) along the first turned axis
    b = -uv[:, :1] * s + uv[:, 1:] * c
    k = int(np.argmin(np.ptp(a, axis=0) * np.ptp(b, axis=0)))
    e1 = c[k] * axes[:, 0] + s[k] * axes[:, 1]
    e2 = -s[k] * axes[:, 0] + c[k] * axes[:, 1]
    return np.column_stack([e1, e2, axes[:, 2]])


def _best_split(local: np.ndarray, ocfg: ObstacleConfig):
    """(mask, ~mask) of the split of the points (N, 3, in their principal frame) whose
    halves' boxes (in that frame) have the least total volume, when that saves
    min_split_gain of the whole box's; else None. Volumes count a small thickness
    (margin_m) so that flat patches compare."""
    pad = 2 * max(ocfg.margin_m, 1e-3)
    whole = np.prod(np.ptp(local, axis=0) + pad)
    best, best_mask = (1 - ocfg.min_split_gain) * whole, None
    n, m = len(local), ocfg.min_points
    for k in range(3):
        order = np.argsort(local[:, k])
        s = local[order]
        # Prefix and suffix boxes of the sorted points.
        lo_f, hi_f = np.minimum.accumulate(s), np.maximum.accumulate(s)
        lo_b = np.minimum.accumulate(s[::-1])[::-1]
        hi_b = np.maximum.accumulate(s[::-1])[::-1]
        for cut in np.unique(np.linspace(m, n - m, _SPLIT_CANDIDATES).astype(int)):
            vol = (np.prod(hi_f[cut - 1] - lo_f[cut - 1] + pad)
                   + np.prod(hi_b[cut] - lo_b[cut] + pad))
            if vol < best:
                best = vol
                best_mask = np.zeros(n, bool)
                best_mask[order[:cut]] = True
    return None if best_mask is None else (best_mask, ~best_mask)
