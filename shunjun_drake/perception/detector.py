"""Target detection in an organized RGB point cloud: crop, self-removal, region growing, HSV, fit.

API: ``detect_targets(cloud, config=None, *, robot=None, q=None, X_AC=None) -> list[Target]``
(pure), and the ``TargetDetector`` LeafSystem around it (``TargetDetector.AddToBuilder``
wires it to a station). ``Target``: ``kind`` (men | kote | do | marker), ``position_C``
(3,) [m] -- the object's centre, not its visible surface --, ``covariance`` (3, 3)
[m^2], ``point_count``, ``color_fraction``, plus ``centroid_C``, ``fit_rms_m``,
``radius_m`` (free-radius estimate, spheres) and ``axis_C`` (cylinders).
``DetectorConfig(kinds=["marker"])`` finds the calibration marker (the green
15 mm sphere on the shinai tip) with the same pipeline.

The pipeline:

1. **Crop**: drop NaN/inf points, points nearer than ``min_distance_m`` or
   farther than ``max_distance_m`` from the camera, and (optionally) outside
   a workspace box in C.
2. **Colour class** of every pixel: the first kind whose HSV range holds it
   (hue in degrees, wrapping through 0 for red when ``hue_min_deg >
   hue_max_deg``; saturation and value in [0, 1]), by a 64^3 RGB look-up.
3. **Self-removal** (when ``robot``, the measured servo angles ``q`` and an
   ``X_AC`` estimate are given): drop points within a capsule around each
   link and the shinai of our own arm, from the seed's forward kinematics.
4. **Region growing** over the pixel grid (PCL's RegionGrowingRGB criteria):
   8-neighbour pixels join when their points are closer than
   ``distance_threshold_m`` [m] *and* their colours closer than
   ``point_color_threshold`` (Euclidean RGB distance, 0-255 units) *and*
   (``join_same_hsv_class``, default) they share a colour class; adjacent
   regions whose mean colours are closer than ``region_color_threshold``
   merge; regions outside [``min_cluster_size``, ``max_cluster_size``]
   points are dropped. Components by union-find over the pixel pairs in one
   compiled pass (grow_regions). With the class gate, uncoloured pixels can
   never form a target region, so they are left out before growing -- the
   same result, a fraction of the work.
5. **Classification**: the seed's rule, a region is of a kind when at least
   ``min_color_fraction`` (60 %) of its points are in that kind's range.
   Regions of one kind whose centroids lie within the object's size merge
   (the kote seen on both sides of its tsuba).
6. **Position and shape**: a robust fit of the kind's shape with its known
   size -- a sphere (men, marker: Gauss-Newton on |p - c| - r) or a capped
   cylinder (do upright, kote horizontal: Levenberg-Marquardt on the signed
   distance, so a visible cap fixes the centre along the axis) -- which
   removes the ~3 cm bias of the visible-surface centroid toward the
   camera. Shape features reject look-alikes: extent, the free-radius
   sphere's radius and RMS (men is round: a red box is not), a ball fitting a
   free sphere better than the cylinder (do is straight), the fit's RMS,
   elongation and the axis direction.

Bad input: NaN/inf points are ignored; an empty or all-invalid frame gives
``[]``; a cloud that is not (H, W, 6) raises ``PerceptionError`` (the system
logs it and outputs ``[]``).

Speed: the per-pixel and per-point loops (crop and colour class, self-removal,
region growing, region statistics, the shape fits) are numba kernels in
perception_kernels.py, compiled on the first call of a process that has no
cached machine code (about 15 s on two busy cores; ``cache=True`` keeps it in
``__pycache__`` for the next process, which loads it in ~0.5 s). Time detection
after a warm-up call.

Cloud convention (camera.py): float array (H, W, 6) of x, y, z [m] in the
camera frame C, then r, g, b in 0..255; invalid points have NaN coordinates.
"""


import functools
import logging
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from shunjun_drake.errors import ConfigError, PerceptionError
from shunjun_drake.perception import kernels as _kernels
from shunjun_drake.robot import JOINT_AXES

log = logging.getLogger(__name__)

#: World up (W +z) in the arm frame A (x right, y down, z forward).
UP_A = np.array([0.0, -1.0, 0.0])


# --------------------------------------------------------------------------
# Configuration
@dataclass
class KindConfig:
    """Colour range and shape of one target kind."""
    # HSV hue range [deg]; hue_min_deg > hue_max_deg wraps through 0 (red).
    hue_min_deg: float = 0.0
    hue_max_deg: float = 360.0
    # Minimum saturation and value, in [0, 1].
    saturation_min: float = 0.45
    value_min: float = 0.12
    # Shape to fit: "sphere" or "cylinder".
    shape: str = "sphere"
    # Known radius [m] (sphere or cylinder); length along the axis [m] (cylinder).
    radius_m: float = 0.045
    length_m: float = 0.0
    # Cylinder axis prior: "up" (the world vertical), "horizontal" or "free".
    axis: str = "up"
    # Largest angle between the fitted and the prior axis [deg]: from the
    # vertical ("up"), or from the viewing direction ("horizontal").
    max_axis_angle_deg: float = 30.0
    # Largest trimmed RMS distance of points from the fitted shape [m].
    max_fit_rms_m: float = 0.004
    # Sphere: the free-radius fit must lie within this fraction of radius_m.
    radius_tolerance: float = 0.35
    # Cylinder: smallest visible extent along the axis / across it ("do is long";
    # occlusion by the opponent's own shinai can cut it to about 1).
    min_elongation: float = 0.0
    # Cylinder: reject a region that a free sphere fits better than this
    # factor times the cylinder's RMS (a ball is round, a cylinder straight
    # along its axis); 0 = off.
    round_ratio: float = 0.0
    # Sphere: largest trimmed RMS of the free-radius sphere fit [m] (a box's
    # faces and edges do not lie on a sphere).
    max_free_rms_m: float = 0.005
    # Largest visible extent of the region [m] (rejects big look-alikes).
    max_extent_m: float = 0.2
    # Fewest points the region needs to count as this kind.
    min_points: int = 25


def _default_kinds() -> dict[str, KindConfig]:
    return {
        "men": KindConfig(hue_min_deg=340, hue_max_deg=12, shape="sphere", radius_m=0.045,
                          max_extent_m=0.12),
        "kote": KindConfig(hue_min_deg=38, hue_max_deg=72, shape="cylinder", radius_m=0.022,
                           length_m=0.06, axis="horizontal", max_extent_m=0.09,
                           max_axis_angle_deg=45.0, max_fit_rms_m=0.006,
                           min_points=15),
        "do": KindConfig(hue_min_deg=200, hue_max_deg=250, shape="cylinder", radius_m=0.04,
                         length_m=0.12, axis="up", min_elongation=0.9, round_ratio=1.3,
                         max_extent_m=0.17),
        "marker": KindConfig(hue_min_deg=95, hue_max_deg=165, shape="sphere", radius_m=0.015,
                             max_extent_m=0.045, min_points=8),
    }


@dataclass
class DetectorConfig:
    """Parameters of detect_targets (SI units; colours in 0-255 RGB units)."""
    # Keep points whose distance from the camera is in [min, max] [m].
    min_distance_m: float = 0.15
    max_distance_m: float = 1.2
    # Optional workspace box in C, [x, y, z] min and max [m] (empty: none).
    workspace_min_C: list[float] = field(default_factory=list)
    workspace_max_C: list[float] = field(default_factory=list)
    # Self-removal: capsule radii around the arm's links and the shinai, plus
    # a margin for the model's error [m]. Used when joint angles and X_AC are given.
    arm_radius_m: float = 0.035
    shinai_radius_m: float = 0.045
    self_margin_m: float = 0.01
    # Region growing: neighbour point distance [m], point colour distance
    # [RGB units], region mean colour distance for merging [RGB units].
    distance_threshold_m: float = 0.012
    point_color_threshold: float = 30.0
    region_color_threshold: float = 25.0
    # Region size limits [points].
    min_cluster_size: int = 8
    max_cluster_size: int = 30000
    # Join neighbours (and merge regions) only within one HSV colour class.
    join_same_hsv_class: bool = True
    # The seed's rule: fraction of a region's points in the kind's HSV range.
    min_color_fraction: float = 0.6
    # Most points a shape fit uses (evenly subsampled beyond).
    max_fit_points: int = 150
    # Kinds to report, and the colour and shape of every kind.
    kinds: list[str] = field(default_factory=lambda: ["men", "kote", "do"])
    kind_config: dict[str, KindConfig] = field(default_factory=_default_kinds)
    # World up in C when no X_AC estimate is given (default: the seed camera's).
    up_C: list[float] = field(default_factory=lambda: _seed_up_C())

    def validate(self, source: str = "DetectorConfig") -> "DetectorConfig":
        if not 0 <= self.min_distance_m < self.max_distance_m:
            raise ConfigError(f"{source}: need 0 <= min_distance_m ({self.min_distance_m}) < "
                              f"max_distance_m ({self.max_distance_m}) [m]")
        if bool(self.workspace_min_C) != bool(self.workspace_max_C) or (
                self.workspace_min_C and (len(self.workspace_min_C) != 3
                                          or len(self.workspace_max_C) != 3)):
            raise ConfigError(f"{source}: workspace_min_C and workspace_max_C must both be "
                              f"empty or 3 numbers [m], got {self.workspace_min_C} and "
                              f"{self.workspace_max_C}")
        for name in ("distance_threshold_m", "point_color_threshold", "region_color_threshold"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{source}: `{name}` = {getattr(self, name)} must be > 0")
        if not 1 <= self.min_cluster_size <= self.max_cluster_size:
            raise ConfigError(f"{source}: need 1 <= min_cluster_size ({self.min_cluster_size})"
                              f" <= max_cluster_size ({self.max_cluster_size})")
        if not 0 < self.min_color_fraction <= 1:
            raise ConfigError(f"{source}: `min_color_fraction` = {self.min_color_fraction} "
                              f"must be in (0, 1]")
        for k in self.kinds:
            if k not in self.kind_config:
                raise ConfigError(f"{source}: kind `{k}` has no entry in kind_config; known "
                                  f"kinds are {sorted(self.kind_config)}")
        for k, kc in self.kind_config.items():
            if kc.shape not in ("sphere", "cylinder"):
                raise ConfigError(f"{source}: kind `{k}` shape `{kc.shape}` must be \"sphere\""
                                  f" or \"cylinder\"")
            if kc.axis not in ("up", "horizontal", "free"):
                raise ConfigError(f"{source}: kind `{k}` axis `{kc.axis}` must be \"up\", "
                                  f"\"horizontal\" or \"free\"")
            if not kc.radius_m > 0 or (kc.shape == "cylinder" and not kc.length_m > 0):
                raise ConfigError(f"{source}: kind `{k}` needs radius_m > 0 (and length_m > 0 "
                                  f"for a cylinder), got {kc.radius_m}, {kc.length_m}")
        if len(self.up_C) != 3 or not np.linalg.norm(self.up_C) > 0:
            raise ConfigError(f"{source}: `up_C` must be a non-zero 3-vector, got {self.up_C}")
        return self


def _seed_up_C() -> list[float]:
    from shunjun_drake.scene.placement import seed_X_AC
    return [float(v) for v in seed_X_AC().rotation().inverse() @ UP_A]


def load_detector_config(filename=None, *, data: str | None = None) -> DetectorConfig:
    """DetectorConfig from YAML (file or string), checked."""
    from pydrake.common.yaml import yaml_load_typed
    try:
        if filename is not None:
            cfg = yaml_load_typed(schema=DetectorConfig, filename=str(filename),
                                  defaults=DetectorConfig())
        else:
            cfg = yaml_load_typed(schema=DetectorConfig, data=data, defaults=DetectorConfig())
    except (RuntimeError, ValueError, TypeError) as e:
        raise ConfigError(f"detector config {filename or '<yaml>'}: {e}") from e
    return cfg.validate(str(filename or "<yaml>"))


@dataclass
class Target:
    """A detected target in the camera frame C."""
    kind: str                    # men | kote | do | marker
    position_C: np.ndarray       # (3,) centre of the object [m]
    covariance: np.ndarray       # (3, 3) of position_C [m^2]
    point_count: int             # points in the region
    color_fraction: float        # fraction of them in the kind's HSV range
    centroid_C: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # (3,) [m]
    fit_rms_m: float = math.nan  # trimmed RMS residual of the shape fit [m]
    radius_m: float = math.nan   # free-radius estimate (spheres) [m]
    axis_C: np.ndarray | None = None  # (3,) cylinder axis


# --------------------------------------------------------------------------
# Pure steps
def check_cloud(cloud) -> np.ndarray:
    """The cloud as float32 (H, W, 6); PerceptionError if it has another shape."""
    a = np.asarray(cloud)
    if a.ndim != 3 or a.shape[2] != 6 or a.shape[0] < 2 or a.shape[1] < 2:
        raise PerceptionError(f"point cloud has shape {a.shape}; expected an organized "
                              f"(H, W, 6) array of x y z [m] r g b (camera.py)")
    if not np.issubdtype(a.dtype, np.number):
        raise PerceptionError(f"point cloud has dtype {a.dtype}; expected float")
    return a.astype(np.float32, copy=False)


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


def _crop_classify(cloud: np.ndarray, cfg: DetectorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices (N,) of the pixels crop_mask keeps, and their classes (point_classes).

    One compiled pass (perception_kernels.crop_classify) with the tests of
    _crop_points in float32; with ``join_same_hsv_class`` pixels of class 0
    are left out too (regions never cross classes, so a region of uncoloured
    pixels could never pass the colour rule: the same result).
    """
    flat = np.ascontiguousarray(cloud.reshape(-1, 6))
    box = bool(cfg.workspace_min_C)
    lo = np.asarray(cfg.workspace_min_C if box else [0, 0, 0], np.float32)
    hi = np.asarray(cfg.workspace_max_C if box else [0, 0, 0], np.float32)
    return _kernels.crop_classify(flat, np.float32(cfg.max_distance_m),
                                  np.float32(cfg.min_distance_m ** 2),
                                  np.float32(cfg.max_distance_m ** 2), box, lo, hi,
                                  _class_lut(_class_ranges(cfg)).reshape(-1),
                                  bool(cfg.join_same_hsv_class))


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
    with a bounding-box test per capsule (perception_kernels.capsule_mask).
    """
    if len(xyz) == 0:
        return np.zeros(0, bool)
    return _kernels.capsule_mask(np.ascontiguousarray(xyz), np.asarray(segments, np.float64),
                                 np.asarray(radii, np.float64))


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
    h = hsv[:, 0]
    if kc.hue_min_deg <= kc.hue_max_deg:
        hue_ok = (h >= kc.hue_min_deg) & (h <= kc.hue_max_deg)
    else:
        hue_ok = (h >= kc.hue_min_deg) | (h <= kc.hue_max_deg)
    return hue_ok & (hsv[:, 1] >= kc.saturation_min) & (hsv[:, 2] >= kc.value_min)


def region_grow(cloud: np.ndarray, mask: np.ndarray, cfg: DetectorConfig,
                classes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Region growing over the organized grid (PCL RegionGrowingRGB criteria).

    Every masked pixel is tested against its 8 neighbours; a pair joins when
    the points are within ``distance_threshold_m`` [m] and the colours within
    ``point_color_threshold`` (Euclidean RGB distance, 0-255 units).
    Connected components of the joined pairs are the first regions; adjacent
    regions (near pairs that failed only the colour test) whose mean colours
    are within ``region_color_threshold`` [RGB units] then merge; regions
    outside [min_cluster_size, max_cluster_size] points get label -1.

    ``classes`` (H, W) int, optional: each pixel's HSV colour class (0 = none,
    k = the k-th kind); neighbours and regions of different classes never
    join. Without it a chain of anti-aliased or shaded pixels can walk from a
    blue do into the grey body it is embedded in, as RGB distances alone allow.

    Returns:
        (pixels, labels, n): the flat indices (N,) of the masked pixels (the
        order of ``np.flatnonzero(mask)``), their region labels (N,) in
        [0, n) or -1, and the number n of kept regions.
    """
    H, W = mask.shape
    pixels = np.flatnonzero(mask)
    pts = cloud.reshape(-1, 6)[pixels]
    cls = None if classes is None else classes.reshape(-1)[pixels]
    labels, n = grow_regions(pixels, pts, cls, W, cfg)
    return pixels, labels, n


def grow_regions(pixels: np.ndarray, pts: np.ndarray, cls: np.ndarray | None, width: int,
                 cfg: DetectorConfig) -> tuple[np.ndarray, int]:
    """Region labels (N,) in [0, n) or -1, and n, of points (N, 6) at flat pixels (N,).

    The criteria of region_grow in one compiled pass (perception_kernels.grow):
    union-find over the 8-neighbour pairs in pixel order, each pair tested in
    float32 as a whole-grid numpy test would; then the region-colour merge on
    the first regions' mean colours and the size limits. ``pixels`` must be
    ascending (np.flatnonzero order). Labels are numbered by each region's
    first pixel without a failed pair (else its first pixel), the numbering of
    the earlier ndimage.label + csgraph version.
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


@functools.lru_cache(maxsize=8)
def _class_lut(ranges: tuple) -> np.ndarray:
    """(64, 64, 64) int8 class of every RGB cell (4 units wide, its centre's HSV).

    A pure memo keyed by the kinds' HSV ranges; classifying by table look-up
    costs a tenth of computing HSV per pixel.
    """
    v = np.arange(64, dtype=np.float32) * 4 + 1.5
    rgb = np.stack(np.meshgrid(v, v, v, indexing="ij"), axis=-1).reshape(-1, 3)
    hsv = rgb_to_hsv(rgb)
    cls = np.zeros(len(rgb), np.int8)
    for k, r in enumerate(ranges):
        kc = KindConfig(hue_min_deg=r[0], hue_max_deg=r[1], saturation_min=r[2], value_min=r[3])
        cls[(cls == 0) & in_hsv_range(hsv, kc)] = k + 1
    return cls.reshape(64, 64, 64)


def _class_ranges(cfg: DetectorConfig) -> tuple:
    return tuple((kc.hue_min_deg, kc.hue_max_deg, kc.saturation_min, kc.value_min)
                 for kc in (cfg.kind_config[k] for k in cfg.kinds))


def point_classes(rgb: np.ndarray, cfg: DetectorConfig) -> np.ndarray:
    """(N,) int8 HSV class of colours (N, 3) in 0..255: 0 none, k for cfg.kinds[k-1].

    The first kind whose HSV range holds the colour wins; colours are looked
    up at 4-unit RGB resolution (NaN colours count as black: no class).
    """
    lut = _class_lut(_class_ranges(cfg)).reshape(-1)
    with np.errstate(invalid="ignore"):
        q = np.clip(rgb, 0, 255).astype(np.uint8) >> 2
    cell = q[:, 0].astype(np.intp) << 12
    cell |= q[:, 1].astype(np.intp) << 6
    cell |= q[:, 2]
    return lut[cell]


def pixel_classes(cloud: np.ndarray, mask: np.ndarray, cfg: DetectorConfig) -> np.ndarray:
    """(H, W) int8 HSV class per pixel: 0 none, k for cfg.kinds[k-1], -1 masked out."""
    flat = np.flatnonzero(mask)
    out = np.full(mask.shape, -1, np.int8)
    out.flat[flat] = point_classes(cloud.reshape(-1, 6)[flat, 3:], cfg)
    return out


# --------------------------------------------------------------------------
# Shape fits (robust Gauss-Newton with known size)
def _trim_weights(res: np.ndarray, floor: float = 0.0015) -> np.ndarray:
    """0/1 weights keeping residuals within 2.5 robust sigmas (sigma from the mean
    absolute residual of the points within 3 times it, cheaper than a median)."""
    a = np.abs(res)
    n = len(a)
    s = 1.2533 * float(np.add.reduce(a)) / max(n, 1)
    keep = a <= 3 * s
    k = int(np.count_nonzero(keep))
    if k:
        s = 1.2533 * float(np.add.reduce(a[keep])) / k
    return (a <= 2.5 * max(s, floor)).astype(float)


def fit_sphere(P: np.ndarray, radius: float, iterations: int = 6, start=None
               ) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre (3,), its covariance (3, 3) and trimmed RMS [m] of a sphere of known radius.

    Gauss-Newton on |p - c| - r with trimmed weights, from the centroid
    pushed 0.7 radius away from the camera (the visible cap faces the
    camera at the origin of C); compiled (perception_kernels.fit_sphere).
    """
    P = np.ascontiguousarray(P, float)
    m = P.mean(axis=0)
    c = m + radius * 0.7 * m / max(math.sqrt(m @ m), 1e-9) if start is None else start
    c, cov, rms = _kernels.fit_sphere(P, float(radius), int(iterations),
                                      np.asarray(c, float).copy())
    return c, cov, float(rms)


def _lstsq_normal(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least squares by the normal equations (small, centred problems), lstsq if singular."""
    try:
        return np.linalg.solve(A.T @ A, A.T @ b)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(A, b, rcond=None)[0]


def fit_sphere_free(P: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic sphere fit (centre, radius), for the roundness check.

    One linear solve on the points taken about their mean (which keeps the
    normal equations well conditioned): |q|^2 = 2 c.q + k.
    """
    m = P.mean(axis=0)
    A = np.empty((len(P), 4))
    np.multiply(P - m, 2.0, out=A[:, :3])
    A[:, 3] = 1.0
    b = 0.25 * np.einsum("nk,nk->n", A[:, :3], A[:, :3])
    sol = _lstsq_normal(A, b)
    c = sol[:3]
    r2 = sol[3] + c @ c
    return m + c, float(math.sqrt(r2)) if r2 > 0 else math.nan


def _cross(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross is slow for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _free_sphere_rms(P: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Centre, radius and trimmed RMS [m] of the free (algebraic) sphere fit (compiled)."""
    c, r, rms = _kernels.free_sphere_rms(np.ascontiguousarray(P, float))
    return c, float(r), float(rms)


def _perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = (1.0, 0.0, 0.0) if abs(a[0]) < 0.9 else (0.0, 1.0, 0.0)
    e1 = _cross(a, t)
    e1 /= math.sqrt(e1 @ e1)
    return e1, _cross(a, e1)


def capped_cylinder_sdf(P: np.ndarray, c: np.ndarray, a: np.ndarray, radius: float,
                        length: float) -> np.ndarray:
    """Signed distance [m] of points (N, 3) from a solid cylinder (centre c, unit axis a)."""
    return _sdf_and_jacobian(P, c, a, radius, length, None)[0]


def _sdf_and_jacobian(P, c, a, radius, length, axis_dirs):
    """Capped-cylinder signed distance and its Jacobian w.r.t. (c, axis turns along axis_dirs)."""
    d = P - c
    t = d @ a
    radial = d - t[:, None] * a
    rho = np.sqrt(np.einsum("nk,nk->n", radial, radial))
    u = radial / np.maximum(rho, 1e-9)[:, None]
    qr, qt = rho - radius, np.abs(t) - 0.5 * length
    pr, pt = np.maximum(qr, 0.0), np.maximum(qt, 0.0)
    out = np.sqrt(pr * pr + pt * pt)
    inside = out == 0
    res = np.where(inside, np.maximum(qr, qt), out)
    if axis_dirs is None:
        return res, None
    # weights of the lateral and cap terms in the derivative
    safe = np.maximum(out, 1e-12)
    wr = np.where(inside, qr >= qt, pr / safe)
    wt = np.where(inside, qr < qt, pt / safe)
    J = np.empty((len(P), 3 + len(axis_dirs)))
    ws = np.where(t >= 0, wt, -wt)
    J[:, :3] = -(wr[:, None] * u + ws[:, None] * a)
    for i, e in enumerate(axis_dirs):
        J[:, 3 + i] = ws * (d @ e) - wr * t * (u @ e)
    return res, J


def refine_capped_cylinder(P: np.ndarray, c: np.ndarray, a: np.ndarray, radius: float,
                           length: float, *, mode: str, up: np.ndarray, a0: np.ndarray,
                           max_turn_deg: float, iterations: int = 4):
    """Levenberg-Marquardt on the capped cylinder's signed distance (known size).

    Fits the centre itself (not just the axis line): points on a visible cap
    fix it along the axis, the lateral surface across it. ``mode``: "up" and
    "free" let the axis turn both ways; "horizontal" only about ``up``, at
    most ``max_turn_deg`` from ``a0``. Along directions the points leave
    free, the damping keeps the starting value. Returns (centre, axis, rms).
    """
    c, a, rms = _kernels.refine_capped_cylinder(
        np.ascontiguousarray(P, float), np.asarray(c, float), np.asarray(a, float),
        float(radius), float(length), mode == "horizontal", np.asarray(up, float),
        np.asarray(a0, float), math.radians(max_turn_deg), int(iterations))
    return c, a, float(rms)


def axis_circle(P: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Algebraic circle fit of the points projected along the unit axis a.

    Returns a point on the fitted axis line (3,), the radius and the RMS [m].
    A cylinder about a collapses onto one circle of its radius; a ball gives
    a smaller circle with a large RMS (its parallels have different radii).
    """
    c, r, rms = _kernels.axis_circle(np.ascontiguousarray(P, float), np.asarray(a, float))
    return c, float(r), float(rms)


def _robust_range(t: np.ndarray) -> tuple[float, float]:
    """The 2nd and 98th percentiles (by partition, cheaper than np.percentile)."""
    n = len(t)
    k = min(n - 1, max(0, int(0.02 * n)))
    part = np.partition(t, (k, n - 1 - k))
    return float(part[k]), float(part[n - 1 - k])


def _locate_cylinder(P, kc: KindConfig, up: np.ndarray, circle=None):
    """Centre, covariance, rms, axis and elongation of a cylinder target.

    The start: the axis prior (world vertical, or the horizontal viewing
    direction), the centroid pushed back by the radius, and along the axis
    the visible extent's middle -- or, when part of the object is hidden,
    the cap the camera sees (the top cap of an upright cylinder seen from
    above, the near cap of one seen along its axis) plus half the length.
    Then the capped-cylinder fit of refine_capped_cylinder.
    """
    m = P.mean(axis=0)
    v = m / np.linalg.norm(m)
    if kc.axis == "up":
        a0 = up
    else:
        a0 = v - (v @ up) * up
        a0 = a0 / np.linalg.norm(a0)
        if kc.axis == "free":
            a0 = np.linalg.eigh(np.cov((P - m).T))[1][:, 2]
    push = v - (v @ a0) * a0
    push = push / max(np.linalg.norm(push), 1e-9)
    c0 = m + 0.7 * kc.radius_m * push
    # A circle fitted to the points projected along the axis places the axis
    # line when the lateral surface shows (not for a cap seen end-on).
    # (``circle``: axis_circle(P, up) when the caller has it, for axis "up".)
    c_axis, r_axis, _ = circle if circle is not None and kc.axis == "up" else axis_circle(P, a0)
    if 0.6 * kc.radius_m < r_axis < 1.6 * kc.radius_m:
        c_axis = c_axis + (kc.radius_m - r_axis) * push
        if (c_axis - m) @ v > 0:  # behind the surface, as it must be
            c0 = c_axis
    t = (P - c0) @ a0
    t_lo, t_hi = _robust_range(t)
    view_dot = abs(a0 @ v)
    if t_hi - t_lo >= 0.85 * kc.length_m:
        t_c = 0.5 * (t_lo + t_hi)
    elif kc.axis == "up" and (-(c0 + t_hi * a0)) @ a0 > 0:
        t_c = t_hi - 0.5 * kc.length_m  # the camera sees the top cap
    elif view_dot >= 0.5:
        t_c = t_lo + 0.5 * kc.length_m if a0 @ v > 0 else t_hi - 0.5 * kc.length_m
    else:
        t_c = 0.5 * (t_lo + t_hi)
    centre, a, rms = refine_capped_cylinder(P, c0 + t_c * a0, a0, kc.radius_m, kc.length_m,
                                            mode=kc.axis, up=up, a0=a0,
                                            max_turn_deg=kc.max_axis_angle_deg)
    if kc.axis == "up" and a @ up < 0:
        a = -a
    d = P - centre
    t = d @ a
    radial = d - np.outer(t, a)
    e1, e2 = _perp_basis(a)
    lo, hi = _robust_range(t)
    extent = float(hi - lo)
    across = max(np.ptp(radial @ e1), np.ptp(radial @ e2), 1e-6)
    n = max(len(P), 1)
    sigma_ax = max(kc.length_m * 0.15, rms)
    cov = (max(rms, 1e-3) ** 2 * 4.0 / n) * (np.outer(e1, e1) + np.outer(e2, e2)) + (
        sigma_ax ** 2 / max(1.0, n / 10.0)) * np.outer(a, a)
    return centre, cov, rms, a, extent / across


# --------------------------------------------------------------------------
def detect_targets(cloud, config: DetectorConfig | None = None, *, robot=None, q=None,
                   X_AC: RigidTransform | None = None) -> list[Target]:
    """Targets in an organized cloud (H, W, 6) in C; see the module docstring.

    Args:
        cloud: x y z [m] r g b per pixel; NaN/inf points are ignored.
        config: DetectorConfig (defaults when None).
        robot, q, X_AC: the controller's RobotParams, the measured servo angles
            [rad] (5,) and the estimated camera pose in A; when all three are
            given our own arm and shinai are removed from the cloud, and the
            world's vertical is taken from X_AC instead of ``config.up_C``.

    Raises:
        PerceptionError: the cloud is not an (H, W, 6) numeric array.
    """
    cfg = config or DetectorConfig()
    cloud = check_cloud(cloud)
    H, W, _ = cloud.shape
    idx, cls = _crop_classify(cloud, cfg)
    up = np.asarray(cfg.up_C, float)
    if X_AC is not None:
        up = X_AC.rotation().inverse() @ UP_A
    up = up / np.linalg.norm(up)
    pts = cloud.reshape(-1, 6)[idx]
    # Self-removal after the colour mask: on far fewer points, same result.
    if robot is not None and q is not None and X_AC is not None and len(idx):
        q = np.asarray(q, float)
        if q.shape == (5,) and np.all(np.isfinite(q)):
            seg, radii = robot_capsules_C(q, robot, X_AC, cfg)
            keep = ~self_mask(pts[:, :3], seg.astype(np.float32), radii)
            idx, pts, cls = idx[keep], pts[keep], cls[keep]
        else:
            log.warning("joint angles %s are not 5 finite numbers; self-removal skipped", q)
    labels, n = grow_regions(idx, pts, cls if cfg.join_same_hsv_class else None, W, cfg)
    if n == 0:
        return []
    kinds = list(cfg.kinds)
    counts, per_class, box_lo, box_hi, order, starts = _kernels.region_stats(
        pts, labels, n, cls, len(kinds))
    fractions = per_class / counts[:, None]
    best = np.argmax(fractions, axis=1)
    # Candidate regions per kind; pieces of one object split by an occluder
    # (the kote around its tsuba) are merged when their centroids are closer
    # than the object's size.
    groups: dict[str, list[list[int]]] = {}
    for region in np.flatnonzero(fractions[np.arange(n), best] >= cfg.min_color_fraction):
        kind = kinds[best[region]]
        groups.setdefault(kind, []).append([int(region)])
    xyz = pts[:, :3]
    targets: list[Target] = []
    for kind, regions in groups.items():
        kc = cfg.kind_config[kind]
        size = max(2 * kc.radius_m, kc.length_m if kc.shape == "cylinder" else 0.0)
        cents = {r[0]: xyz[order[starts[r[0]]:starts[r[0] + 1]]].mean(axis=0) for r in regions}
        boxes = {r: (box_lo[r], box_hi[r]) for r in cents}
        merged: list[list[int]] = []
        for r in sorted(cents, key=lambda r: -counts[r]):
            for g in merged:
                lo = np.minimum(boxes[r][0], np.min([boxes[x][0] for x in g], axis=0))
                hi = np.maximum(boxes[r][1], np.max([boxes[x][1] for x in g], axis=0))
                if (np.linalg.norm(cents[r] - cents[g[0]]) <= size
                        and np.max(hi - lo) <= kc.max_extent_m):
                    g.append(r)
                    break
            else:
                merged.append([r])
        for g in merged:
            idx = np.concatenate([order[starts[r]:starts[r + 1]] for r in g])
            if len(idx) < kc.min_points:
                continue
            frac = float(sum(fractions[r, best[r]] * counts[r] for r in g) / len(idx))
            t = _locate(xyz[idx].astype(float), kind, kc, up, frac, cfg.max_fit_points)
            if t is not None:
                targets.append(t)
    return targets


def _locate(P: np.ndarray, kind: str, kc: KindConfig, up: np.ndarray,
            fraction: float, max_fit_points: int = 150) -> Target | None:
    count = len(P)
    lo, hi, centroid = _kernels.bounds_mean(P)
    extent = float(np.max(hi - lo))
    if extent > kc.max_extent_m:  # the cheapest feature first
        log.debug("%s candidate of %d points rejected: extent %.3f m > %.3f m", kind, count,
                  extent, kc.max_extent_m)
        return None
    # Shape features on every point (one linear solve); the iterative fits
    # need a hundred or two points, not thousands.
    c_free, r_free, rms_free = _free_sphere_rms(P)
    if len(P) > max_fit_points:
        P = P[::-(-len(P) // max_fit_points)]
    if kc.shape == "sphere":
        if not (abs(r_free - kc.radius_m) <= kc.radius_tolerance * kc.radius_m):
            log.debug("%s candidate rejected: free radius %.4f m vs %.4f m", kind, r_free,
                      kc.radius_m)
            return None
        if rms_free > kc.max_free_rms_m:
            log.debug("%s candidate rejected: not round (free sphere rms %.4f m)", kind,
                      rms_free)
            return None
        # The free fit's centre, moved along the view ray by the radius
        # difference, starts the known-radius fit next to its answer.
        dirn = c_free / max(float(np.linalg.norm(c_free)), 1e-9)
        c, cov, rms = fit_sphere(P, kc.radius_m, start=c_free + (kc.radius_m - r_free) * dirn)
        if rms > kc.max_fit_rms_m:
            log.debug("%s candidate rejected: sphere fit rms %.4f m", kind, rms)
            return None
        return Target(kind, c, cov, count, fraction, centroid, rms, r_free)
    circle = None
    if kc.axis == "up":  # cheap pre-check: straight about the vertical
        circle = axis_circle(P, up)
        _, r_axis, rms_axis = circle
        if not (0.6 * kc.radius_m < r_axis < 1.6 * kc.radius_m
                and rms_axis <= 1.2 * kc.max_fit_rms_m):
            log.debug("%s candidate rejected: not a cylinder about the vertical (circle r "
                      "%.4f m, rms %.4f m)", kind, r_axis, rms_axis)
            return None
    if kc.min_elongation > 0:  # cheap pre-check on the principal extents
        elong = _kernels.principal_elongation(P, P.mean(axis=0))
        if elong < kc.min_elongation:
            log.debug("%s candidate rejected: principal elongation %.2f", kind, elong)
            return None
    c, cov, rms, axis, elongation = _locate_cylinder(P, kc, up, circle)
    if rms > kc.max_fit_rms_m:
        log.debug("%s candidate rejected: cylinder fit rms %.4f m", kind, rms)
        return None
    if kc.round_ratio > 0 and rms_free < kc.round_ratio * rms:
            log.debug("%s candidate rejected: round (a %.3f m sphere fits it within %.4f m, "
                      "the cylinder within %.4f m)", kind, r_free, rms_free, rms)
            return None
    if elongation < kc.min_elongation:
        log.debug("%s candidate rejected: elongation %.2f < %.2f", kind, elongation,
                  kc.min_elongation)
        return None
    if kc.axis == "up" and abs(axis @ up) < math.cos(math.radians(kc.max_axis_angle_deg)):
        log.debug("%s candidate rejected: axis %.0f deg from vertical", kind,
                  math.degrees(math.acos(min(1.0, abs(axis @ up)))))
        return None
    return Target(kind, c, cov, count, fraction, centroid, rms, math.nan, axis)


# --------------------------------------------------------------------------
class TargetDetector(LeafSystem):
    """Detects the coloured targets in the camera's organized point cloud.

    .. pydrake_system::

        name: TargetDetector
        input_ports:
        - point_cloud_C
        - position_measured (optional)
        - X_AC (optional)
        output_ports:
        - targets_C

    ``point_cloud_C``: AbstractValue ndarray (H, W, 6) (camera.py).
    ``position_measured``: servo angles [rad] (5); with ``X_AC`` (AbstractValue
    RigidTransform, the controller's camera pose estimate in A) it enables
    self-removal of our arm. ``targets_C``: AbstractValue list[Target].
    A malformed cloud gives an empty list and a logged error, never an exception.
    """

    def __init__(self, config: DetectorConfig | None = None, *, robot=None):
        super().__init__()
        self._cfg = (config or DetectorConfig()).validate()
        self._robot = robot
        self._cloud = self.DeclareAbstractInputPort(
            "point_cloud_C", AbstractValue.Make(np.zeros((1, 1, 6), np.float32)))
        self._q = self.DeclareVectorInputPort("position_measured", 5)
        self._X_AC = self.DeclareAbstractInputPort("X_AC", AbstractValue.Make(RigidTransform()))
        self.DeclareAbstractOutputPort("targets_C", lambda: AbstractValue.Make([]),
                                       self._calc_targets)

    @staticmethod
    def AddToBuilder(builder, station, *, config: DetectorConfig | None = None, robot=None,
                     X_AC: RigidTransform | None = None, name: str = "target_detector"
                     ) -> "TargetDetector":
        """Add a detector wired to ``station``'s ``point_cloud_C`` (and, given ``robot``,
        its ``position_measured`` plus a constant ``X_AC`` estimate for self-removal).

        Leaves ``X_AC`` unconnected when it is None, so a calibration system can
        feed it; returns the detector (its ``targets_C`` is for the caller to wire).
        """
        from pydrake.systems.primitives import ConstantValueSource
        det = builder.AddNamedSystem(name, TargetDetector(config, robot=robot))
        builder.Connect(station.GetOutputPort("point_cloud_C"), det.GetInputPort("point_cloud_C"))
        if robot is not None:
            builder.Connect(station.GetOutputPort("position_measured"),
                            det.GetInputPort("position_measured"))
        if X_AC is not None:
            src = builder.AddNamedSystem(f"{name}_X_AC",
                                         ConstantValueSource(AbstractValue.Make(X_AC)))
            builder.Connect(src.get_output_port(), det.GetInputPort("X_AC"))
        return det

    def _calc_targets(self, context, output):
        try:
            q = self._q.Eval(context) if self._q.HasValue(context) else None
            X_AC = self._X_AC.Eval(context) if self._X_AC.HasValue(context) else None
            cloud = self._cloud.Eval(context)
            targets = detect_targets(cloud, self._cfg, robot=self._robot, q=q, X_AC=X_AC)
        except Exception as e:  # keep the diagram running
            log.error("target detection at t=%.3f s failed: %s", context.get_time(), e)
            targets = []
        output.set_value(targets)
