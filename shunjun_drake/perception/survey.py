"""Survey an opponent: fuse a few frames into its profile, and detect with the profile as prior.

``survey_opponent(clouds, config, *, robot, q, X_AC) -> OpponentProfile``
(scene/profile.py) runs the detector on each frame, keeps per kind the shape
found most often and the medians of its size and centre (and their spread),
and describes what is not a target -- the opponent's body, arm, shinai, tsuba
-- as coarse oriented boxes: the points near the targets that are neither a
target nor our own arm, grown into regions by geometry alone, each boxed by
its principal axes. ``profile_detector_config(profile)`` is the detector
config that takes the measured sizes as its prior (a narrow one: the spread
seen, at least ``PRIOR_SIGMA_M``), so the known size snaps in when it fits.
The start of a bout calls ``survey_opponent`` on its first frames;
``shunjun perceive survey`` writes the profile.
"""

import dataclasses
import logging
from collections import Counter

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix

from shunjun_drake.errors import PerceptionError
from shunjun_drake.perception.config import DetectorConfig
from shunjun_drake.perception.detector import detect_targets
from shunjun_drake.perception.segmentation import (
    check_cloud,
    crop_mask,
    grow_regions,
    robot_capsules_C,
    self_mask,
)
from shunjun_drake.rules import TARGET_KINDS
from shunjun_drake.scene.profile import ObstacleBox, OpponentProfile, TargetProfile

log = logging.getLogger(__name__)

#: The narrowest size prior a profile gives the detector [m].
PRIOR_SIGMA_M = 0.002
#: Obstacles are looked for within this of the targets' mean centre [m] ...
OBSTACLE_RADIUS_M = 0.3
#: ... outside this margin around each target [m], in regions of at least this many points,
OBSTACLE_MARGIN_M = 0.012
OBSTACLE_MIN_POINTS = 30
#: ... none of whose half sizes exceeds this (the floor and the walls are not the opponent) [m].
OBSTACLE_MAX_HALF_M = 0.25


def survey_opponent(clouds, config: DetectorConfig | None = None, *, robot=None, q=None,
                    X_AC=None) -> OpponentProfile:
    """The OpponentProfile of a few organized clouds (H, W, 6) in C of one opponent.

    ``robot``, ``q``, ``X_AC`` as detect_targets' (our own arm removed).
    Raises PerceptionError when no frame is given or no target is found in any.
    """
    cfg = config or DetectorConfig()
    clouds = [check_cloud(c) for c in clouds]
    if not clouds:
        raise PerceptionError("survey_opponent needs at least one frame")
    seen: dict[str, list] = {k: [] for k in TARGET_KINDS}
    best_frame, best_count = 0, -1
    for i, cloud in enumerate(clouds):
        targets = detect_targets(cloud, cfg, robot=robot, q=q, X_AC=X_AC)
        for kind in TARGET_KINDS:
            found = [t for t in targets if t.kind == kind]
            if found:
                seen[kind].append(max(found, key=lambda t: t.point_count))
        n = sum(1 for t in targets if t.kind in TARGET_KINDS)
        if n > best_count:
            best_frame, best_count = i, n
    profile = OpponentProfile(frames=len(clouds))
    for kind, found in seen.items():
        if found:
            profile.targets[kind] = _fuse(found)
    if not profile.targets:
        raise PerceptionError(f"no target found in {len(clouds)} frames; is the opponent in "
                              f"the camera's view (`shunjun perceive snapshot`)?")
    profile.obstacles = obstacle_boxes(clouds[best_frame], profile, cfg, robot=robot, q=q,
                                       X_AC=X_AC)
    return profile


def _fuse(found) -> TargetProfile:
    """One kind's detections over the frames -> its profile (the commonest shape's medians)."""
    shape = Counter(t.shape for t in found).most_common(1)[0][0]
    same = [t for t in found if t.shape == shape]
    r = np.array([t.radius_m for t in same])
    n = np.array([t.length_m if np.isfinite(t.length_m) else 0.0 for t in same])
    axis = [0.0, 0.0, 0.0]
    if shape != "sphere":
        a = np.array([t.axis_C for t in same])
        a = a * np.sign(a @ a[0])[:, None]
        m = np.median(a, axis=0)
        axis = [float(v) for v in m / np.linalg.norm(m)]
    return TargetProfile(shape=shape, radius_m=float(np.median(r)),
                         length_m=float(np.median(n)) if shape != "sphere" else 0.0,
                         radius_std_m=float(np.std(r)), length_std_m=float(np.std(n)),
                         position_C=[float(v) for v in np.median([t.position_C for t in same],
                                                                  axis=0)],
                         axis_C=axis, frames=len(same))


def obstacle_boxes(cloud, profile: OpponentProfile, config: DetectorConfig | None = None, *,
                   robot=None, q=None, X_AC=None) -> list[ObstacleBox]:
    """The opponent's non-target parts in one cloud as oriented boxes in C."""
    cfg = config or DetectorConfig()
    cloud = check_cloud(cloud)
    H, W, _ = cloud.shape
    centres = np.array([t.position_C for t in profile.targets.values()])
    reach = np.array([max(t.radius_m, 0.5 * t.length_m) for t in profile.targets.values()])
    flat = cloud.reshape(-1, 6)
    idx = np.flatnonzero(crop_mask(cloud, cfg).reshape(-1))
    pts = flat[idx]
    d = np.linalg.norm(pts[:, None, :3] - centres[None], axis=2)
    keep = (np.linalg.norm(pts[:, :3] - centres.mean(axis=0), axis=1) <= OBSTACLE_RADIUS_M) & (
        np.all(d > reach + OBSTACLE_MARGIN_M, axis=1))
    if robot is not None and q is not None and X_AC is not None:
        seg, radii = robot_capsules_C(np.asarray(q, float), robot, X_AC, cfg)
        keep &= ~self_mask(pts[:, :3], seg.astype(np.float32), radii)
    idx, pts = idx[keep], pts[keep]
    if len(idx) == 0:
        return []
    geometry = dataclasses.replace(cfg, join_same_hsv_class=False, point_color_threshold=1e4,
                                   region_color_threshold=1e4,
                                   min_cluster_size=OBSTACLE_MIN_POINTS)
    labels, n = grow_regions(idx, pts, None, W, geometry)
    boxes = []
    for r in range(n):
        P = pts[labels == r, :3].astype(float)
        m = P.mean(axis=0)
        _, vecs = np.linalg.eigh(np.cov((P - m).T))
        R = vecs[:, ::-1]
        if np.linalg.det(R) < 0:
            R[:, 2] = -R[:, 2]
        local = (P - m) @ R
        lo, hi = np.percentile(local, [2, 98], axis=0)
        half = 0.5 * (hi - lo)
        if np.max(half) > OBSTACLE_MAX_HALF_M:
            continue
        centre = m + R @ (0.5 * (lo + hi))
        rpy = np.degrees(RollPitchYaw(RotationMatrix(R)).vector())
        boxes.append(ObstacleBox(centre_C=[float(v) for v in centre],
                                 half_extents_m=[float(v) for v in half],
                                 rpy_deg=[float(v) for v in rpy], points=len(P)))
    return boxes


def profile_detector_config(profile: OpponentProfile, base: DetectorConfig | None = None
                            ) -> DetectorConfig:
    """``base`` (default DetectorConfig()) with each measured kind's shape and size as its
    prior: the measured shape only, the measured radius (and an upright kind's length)
    known, snapping in when the estimate agrees; the ranges kept."""
    cfg = dataclasses.replace(base or DetectorConfig())
    cfg.kind_config = dict(cfg.kind_config)
    for kind, tp in profile.targets.items():
        if kind not in cfg.kind_config:
            continue
        kc = cfg.kind_config[kind]
        sigma = max(PRIOR_SIGMA_M, tp.radius_std_m, tp.length_std_m)
        if tp.shape == "sphere":
            cfg.kind_config[kind] = dataclasses.replace(kc, radius_m=tp.radius_m,
                                                        size_sigma_m=sigma)
        else:
            # A horizontal kind's measured length may fall short (its far end hides
            # behind its tsuba): its prior stays the base's.
            length = kc.length_m if kc.axis == "horizontal" else min(
                max(tp.length_m, kc.length_min_m), kc.length_max_m)
            cfg.kind_config[kind] = dataclasses.replace(
                kc, shape="cylinder", shapes=[tp.shape], radius_m=tp.radius_m,
                length_m=length, size_sigma_m=sigma)
    return cfg.validate("profile_detector_config")
