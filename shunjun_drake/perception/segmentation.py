"""Segmentation of an organized cloud: crop, HSV colour classes, self-removal, region growing.

Steps 1-4 of detect_targets (perception/detector.py), each on the flat
pixel indices and points (N, 6) the crop keeps. The loops are numba kernels
(perception/kernels.py); the functions here check and convert their inputs.
"""

import functools

import numpy as np
from pydrake.math import RigidTransform

from shunjun_drake.errors import PerceptionError
from shunjun_drake.perception import kernels as _kernels
from shunjun_drake.perception.config import DetectorConfig, KindConfig
from shunjun_drake.robot import JOINT_AXES


def check_cloud(cloud) -> np.ndarray:
    """The cloud as float32 (H, W, 6); PerceptionError if it has another shape."""
    a = np.asarray(cloud)
    if a.ndim != 3 or a.shape[2] != 6 or a.shape[0] < 2 or a.shape[1] < 2:
        raise PerceptionError(f"point cloud has shape {a.shape}; expected an organized "
                              f"(H, W, 6) array of x y z [m] r g b (shunjun_drake.camera)")
    if not np.issubdtype(a.dtype, np.number):
        raise PerceptionError(f"point cloud has dtype {a.dtype}; expected float")
    return a.astype(np.float32, copy=False)


# --------------------------------------------------------------------------
# Crop and colour class
def _crop_points(cloud: np.ndarray, cfg: DetectorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices (N,) and points (N, 6) of the pixels crop_mask keeps.

    One strided pass over z (NaN fails ``z <= max``), then the exact tests on
    the gathered points only; NaN or inf in any coordinate makes the squared
    distance NaN or inf, which fails the range test.
    """
    with np.errstate(invalid="ignore"):
        idx = np.flatnonzero(cloud[..., 2] <= cfg.max_distance_m)
    pts = cloud.reshape(-1, 6)[idx]
    xyz = pts[:, :3]
    with np.errstate(invalid="ignore", over="ignore"):
        d2 = np.einsum("nk,nk->n", xyz, xyz)
        good = (d2 >= cfg.min_distance_m ** 2) & (d2 <= cfg.max_distance_m ** 2)
        if cfg.workspace_min_C:
            good &= (xyz >= np.asarray(cfg.workspace_min_C, np.float32)).all(axis=1)
            good &= (xyz <= np.asarray(cfg.workspace_max_C, np.float32)).all(axis=1)
    return idx[good], pts[good]


def crop_mask(cloud: np.ndarray, cfg: DetectorConfig) -> np.ndarray:
    """(H, W) bool: finite points inside the distance range and the workspace box."""
    idx, _ = _crop_points(cloud, cfg)
    out = np.zeros(cloud.shape[:2], bool)
    out.flat[idx] = True
    return out


def crop_classify(cloud: np.ndarray, cfg: DetectorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices (N,) of the pixels crop_mask keeps, and their colour classes (N,) int8.

    A pixel's class is 0 (none) or k for ``cfg.kinds[k - 1]``, the first kind
    whose HSV range holds its colour, looked up at 4-unit RGB resolution
    (class_lut; NaN colours count as black: no class). One compiled pass
    (kernels.crop_classify) with the tests of _crop_points in float32; with
    ``join_same_hsv_class`` pixels of class 0 are left out too (regions never
    cross classes, so a region of uncoloured pixels could never pass the
    colour rule: the same result).
    """
    flat = np.ascontiguousarray(cloud.reshape(-1, 6))
    box = bool(cfg.workspace_min_C)
    lo = np.asarray(cfg.workspace_min_C if box else [0, 0, 0], np.float32)
    hi = np.asarray(cfg.workspace_max_C if box else [0, 0, 0], np.float32)
    return _kernels.crop_classify(flat, np.float32(cfg.max_distance_m),
                                  np.float32(cfg.min_distance_m ** 2),
                                  np.float32(cfg.max_distance_m ** 2), box, lo, hi,
                                  class_lut(cfg), bool(cfg.join_same_hsv_class))


def rgb_to_hsv(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) 0..255 -> (N, 3) hue [deg], saturation, value in [0, 1]."""
    c = rgb.astype(np.float32) / 255.0
    mx = c.max(axis=1)
    mn = c.min(axis=1)
    d = mx - mn
    r, g, b = c[:, 0], c[:, 1], c[:, 2]
    safe = np.where(d > 0, d, 1.0)
    h = np.where(mx == r, ((g - b) / safe) % 6.0,
                 np.where(mx == g, (b - r) / safe + 2.0, (r - g) / safe + 4.0)) * 60.0
    h = np.where(d > 0, h, 0.0)
    s = np.where(mx > 0, d / np.where(mx > 0, mx, 1.0), 0.0)
    return np.stack([h, s, mx], axis=1)


def in_hsv_range(hsv: np.ndarray, kc: KindConfig) -> np.ndarray:
    """(N,) bool: colours (N, 3) of rgb_to_hsv inside the kind's HSV range."""
    h = hsv[:, 0]
    if kc.hue_min_deg <= kc.hue_max_deg:
        hue_ok = (h >= kc.hue_min_deg) & (h <= kc.hue_max_deg)
    else:
        hue_ok = (h >= kc.hue_min_deg) | (h <= kc.hue_max_deg)
    return hue_ok & (hsv[:, 1] >= kc.saturation_min) & (hsv[:, 2] >= kc.value_min)


def class_lut(cfg: DetectorConfig) -> np.ndarray:
    """(64^3,) int8 colour class of every RGB cell, indexed (r >> 2) << 12 | (g >> 2) << 6 | b >> 2.

    Classifying by table look-up costs a tenth of computing HSV per pixel.
    """
    ranges = tuple((kc.hue_min_deg, kc.hue_max_deg, kc.saturation_min, kc.value_min)
                   for kc in (cfg.kind_config[k] for k in cfg.kinds))
    return _class_lut(ranges).reshape(-1)


def colour_classes(rgb: np.ndarray, cfg: DetectorConfig) -> np.ndarray:
    """The colour class (0 none, k for ``cfg.kinds[k - 1]``) of each RGB triple (..., 3),
    from class_lut as crop_classify looks it up (NaN colours count as black)."""
    c = np.clip(np.nan_to_num(np.asarray(rgb, float)), 0, 255).astype(np.int64)
    return class_lut(cfg)[(c[..., 0] >> 2) << 12 | (c[..., 1] >> 2) << 6 | c[..., 2] >> 2]


@functools.lru_cache(maxsize=8)
def _class_lut(ranges: tuple) -> np.ndarray:
    """(64, 64, 64) int8 class of every RGB cell (4 units wide, its centre's HSV).

    A pure memo keyed by the kinds' HSV ranges.
    """
    v = np.arange(64, dtype=np.float32) * 4 + 1.5
    rgb = np.stack(np.meshgrid(v, v, v, indexing="ij"), axis=-1).reshape(-1, 3)
    hsv = rgb_to_hsv(rgb)
    cls = np.zeros(len(rgb), np.int8)
    for k, r in enumerate(ranges):
        kc = KindConfig(hue_min_deg=r[0], hue_max_deg=r[1], saturation_min=r[2], value_min=r[3])
        cls[(cls == 0) & in_hsv_range(hsv, kc)] = k + 1
    return cls.reshape(64, 64, 64)


# --------------------------------------------------------------------------
# Self-removal
_AXIS_IS_X = np.array([axis == "x" for axis in JOINT_AXES])


def robot_capsules_C(q, robot, X_AC: RigidTransform, cfg: DetectorConfig):
    """Segments (K, 2, 3) in C and radii (K,) of our own arm at servo angles q."""
    L = np.asarray(robot.link_lengths_m, float)
    if L.shape == (3,):  # the calibrated sums (kinematics.forward_kinematics)
        L = np.array([L[0], 0.0, L[1], 0.0, L[2]])
    p = _kernels.arm_points(np.asarray(q, float) + robot.offsets, L, _AXIS_IS_X)
    X_CA = X_AC.inverse()
    pC = (X_CA.rotation().matrix() @ p.T).T + X_CA.translation()
    seg = np.stack([pC[:-1], pC[1:]], axis=1)
    radii = np.full(len(seg), cfg.arm_radius_m)
    radii[-1] = cfg.shinai_radius_m
    return seg, radii + cfg.self_margin_m


def self_mask(xyz: np.ndarray, segments: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(N,) bool: points (N, 3) inside any capsule (segment (2, 3) and radius).

    A point is inside when its distance from the segment, (float64, the
    segment parameter clamped to [0, 1]) is at most the radius; a compiled loop
    with a bounding-box test per capsule (kernels.capsule_mask).
    """
    if len(xyz) == 0:
        return np.zeros(0, bool)
    return _kernels.capsule_mask(np.ascontiguousarray(xyz), np.asarray(segments, np.float64),
                                 np.asarray(radii, np.float64))


# --------------------------------------------------------------------------
# Region growing
def grow_regions(pixels: np.ndarray, pts: np.ndarray, cls: np.ndarray | None, width: int,
                 cfg: DetectorConfig) -> tuple[np.ndarray, int]:
    """Region labels (N,) in [0, n) or -1, and n, of points (N, 6) at flat pixels (N,).

    Region growing over the organized grid (PCL RegionGrowingRGB criteria):
    every point is tested against its 8 neighbours; a pair joins when the
    points are within ``distance_threshold_m`` [m] and the colours within
    ``point_color_threshold`` (Euclidean RGB distance, 0-255 units).
    Connected components of the joined pairs are the first regions; adjacent
    regions (near pairs that failed only the colour test) whose mean colours
    are within ``region_color_threshold`` [RGB units] then merge; regions
    outside [min_cluster_size, max_cluster_size] points get label -1.

    ``cls`` (N,) int, optional: each point's HSV colour class (0 = none,
    k = the k-th kind); neighbours and regions of different classes never
    join. Without it a chain of anti-aliased or shaded pixels can walk from a
    blue do into the grey body it is embedded in, as RGB distances alone allow.

    One compiled pass (kernels.grow): union-find over the 8-neighbour pairs
    in pixel order, each pair tested in float32 as a whole-grid numpy test
    would. ``pixels`` (of an image ``width`` wide) must be ascending
    (np.flatnonzero order). Labels are numbered by each region's first pixel
    without a failed pair (else its first pixel), the numbering of the
    earlier ndimage.label + csgraph version.
    """
    n_pts = len(pixels)
    if n_pts == 0:
        return np.zeros(0, np.intp), 0
    pixels = np.ascontiguousarray(pixels, np.int64)
    height = int(pixels[-1]) // width + 1
    key = np.zeros(n_pts, np.int16) if cls is None else np.ascontiguousarray(cls, np.int16)
    labels, n = _kernels.grow(pixels, np.ascontiguousarray(pts, np.float32), key, height,
                              int(width), np.float32(cfg.distance_threshold_m ** 2),
                              np.float32(cfg.point_color_threshold ** 2),
                              float(cfg.region_color_threshold ** 2),
                              int(cfg.min_cluster_size), int(cfg.max_cluster_size))
    return labels, int(n)
