"""Target detection in an organized RGB point cloud: crop, self-removal, region growing, HSV, fit.

The pipeline (``detect_targets(cloud, config) -> list[Target]``):

1. **Crop**: drop NaN/inf points, points nearer than ``min_distance_m`` or
   farther than ``max_distance_m`` from the camera, and (optionally) outside
   a workspace box in C.
2. **Self-removal** (when the measured joint angles and an X_AC estimate are
   given): drop points within a capsule around each link and the shinai of
   our own arm, from the seed's forward kinematics.
3. **Region growing** over the pixel grid (PCL's RegionGrowingRGB criteria,
   vectorised): 8-neighbour pixels are joined when their points are closer
   than ``distance_threshold_m`` [m] *and* their colours closer than
   ``point_color_threshold`` (Euclidean RGB distance, 0-255 units); then
   adjacent regions whose mean colours are closer than
   ``region_color_threshold`` (same units) merge; regions with fewer than
   ``min_cluster_size`` or more than ``max_cluster_size`` points are dropped.
   Components come from ``scipy.sparse.csgraph.connected_components``.
4. **Classification**: a region is of a kind when at least
   ``min_color_fraction`` (the seed's 60 %) of its points fall in that
   kind's HSV range (hue in degrees, wrapping through 0 for red when
   ``hue_min_deg > hue_max_deg``; saturation and value in [0, 1]).
5. **Position and shape**: a robust Gauss-Newton fit of the kind's shape
   with its known size -- a sphere (men, marker) or a cylinder (do: its axis
   near the world's vertical; kote: horizontal) -- which removes the
   visible-surface centroid's bias toward the camera. Shape features reject
   look-alikes: the fit's RMS residual, the free-radius sphere fit (men is
   round), elongation along the axis (do is long) and the axis direction.

Cloud convention (camera.py): float array (H, W, 6) of x, y, z [m] in the
camera frame C, then r, g, b in 0..255; invalid points have NaN coordinates.
"""


import logging
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from .errors import ConfigError, PerceptionError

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
    # Largest angle between the fitted and the prior axis [deg] ("up" only).
    max_axis_angle_deg: float = 30.0
    # Largest trimmed RMS distance of points from the fitted shape [m].
    max_fit_rms_m: float = 0.004
    # Sphere: the free-radius fit must lie within this fraction of radius_m.
    radius_tolerance: float = 0.35
    # Cylinder: smallest visible extent along the axis / across it ("do is long").
    min_elongation: float = 0.0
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
                           min_points=15),
        "do": KindConfig(hue_min_deg=200, hue_max_deg=250, shape="cylinder", radius_m=0.04,
                         length_m=0.12, axis="up", min_elongation=1.2, max_extent_m=0.17),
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
    # The seed's rule: fraction of a region's points in the kind's HSV range.
    min_color_fraction: float = 0.6
    # Most points a shape fit uses (evenly subsampled beyond).
    max_fit_points: int = 300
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
    from .scene import seed_X_AC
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


def crop_mask(cloud: np.ndarray, cfg: DetectorConfig) -> np.ndarray:
    """(H, W) bool: finite points inside the distance range and the workspace box.

    NaN or inf in any coordinate makes the squared distance NaN or inf, which
    fails the range test, so bad points drop out without a separate check.
    """
    x, y, z = cloud[..., 0], cloud[..., 1], cloud[..., 2]
    with np.errstate(invalid="ignore", over="ignore"):
        ok = (z >= -cfg.max_distance_m) & (z <= cfg.max_distance_m)  # cheap prefilter
        idx = np.flatnonzero(ok)
        xs, ys, zs = x.flat[idx], y.flat[idx], z.flat[idx]
        d2 = xs * xs + ys * ys + zs * zs
        good = (d2 >= cfg.min_distance_m ** 2) & (d2 <= cfg.max_distance_m ** 2)
        if cfg.workspace_min_C:
            lo, hi = cfg.workspace_min_C, cfg.workspace_max_C
            good &= ((xs >= lo[0]) & (xs <= hi[0]) & (ys >= lo[1]) & (ys <= hi[1])
                     & (zs >= lo[2]) & (zs <= hi[2]))
    out = np.zeros(z.shape, bool)
    out.flat[idx[good]] = True
    return out


def robot_capsules_C(q, robot, X_AC: RigidTransform, cfg: DetectorConfig):
    """Segments (K, 2, 3) in C and radii (K,) of our own arm at servo angles q."""
    from .kinematics import forward_kinematics
    p, _ = forward_kinematics(np.asarray(q, float), robot.link_lengths_m, robot.offsets)
    X_CA = X_AC.inverse()
    pC = (X_CA.rotation().matrix() @ p.T).T + X_CA.translation()
    seg = np.stack([pC[:-1], pC[1:]], axis=1)
    radii = np.full(len(seg), cfg.arm_radius_m)
    radii[-1] = cfg.shinai_radius_m
    return seg, radii + cfg.self_margin_m


def self_mask(xyz: np.ndarray, segments: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(N,) bool: points (N, 3) inside any capsule."""
    inside = np.zeros(len(xyz), bool)
    for (a, b), r in zip(segments, radii):
        ab = b - a
        t = np.clip((xyz - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
        d = xyz - a - t[:, None] * ab
        inside |= np.einsum("nk,nk->n", d, d) <= r * r
    return inside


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


#: Pixel offsets of the 4 "forward" neighbours that make 8-connectivity.
_NEIGHBOURS = ((0, 1), (1, 0), (1, 1), (1, -1))


def region_grow(cloud: np.ndarray, mask: np.ndarray, cfg: DetectorConfig
                ) -> tuple[np.ndarray, np.ndarray, int]:
    """Region growing over the organized grid (PCL RegionGrowingRGB criteria).

    Returns:
        (pixels, labels, n): flat indices (N,) of the masked pixels inside the
        grid, their region labels (N,) in [0, n) or -1 for points in regions
        outside the size limits, and the number n of kept regions.
    """
    H, W = mask.shape
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp), 0
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    sub = cloud[r0:r1, c0:c1]
    m = mask[r0:r1, c0:c1]
    h, w = m.shape
    index = np.full((h, w), -1, np.int64)
    n_pts = int(m.sum())
    index[m] = np.arange(n_pts)
    d_thr2 = np.float32(cfg.distance_threshold_m ** 2)
    c_thr2 = np.float32(cfg.point_color_threshold ** 2)
    # Contiguous channel planes; colours of invalid points zeroed (NaN-safe).
    planes = [np.ascontiguousarray(sub[..., k]) for k in range(6)]
    for k in range(3, 6):
        planes[k] = np.where(m & np.isfinite(planes[k]), planes[k], np.float32(0))
    src, dst, near_src, near_dst = [], [], [], []
    for dr, dc in _NEIGHBOURS:
        a_sl = (slice(0, h - dr), slice(max(0, -dc), w - max(0, dc)))
        b_sl = (slice(dr, h), slice(max(0, dc), w - max(0, -dc)))
        d2 = np.zeros((h - dr, w - abs(dc)), np.float32)
        for k in range(3):
            t = planes[k][a_sl] - planes[k][b_sl]
            d2 += t * t
        c2 = np.zeros_like(d2)
        for k in range(3, 6):
            t = planes[k][a_sl] - planes[k][b_sl]
            c2 += t * t
        with np.errstate(invalid="ignore"):
            near = m[a_sl] & m[b_sl] & (d2 <= d_thr2)
        join = near & (c2 <= c_thr2)
        cross = near & ~join
        ia, ib = index[a_sl], index[b_sl]
        src.append(ia[join])
        dst.append(ib[join])
        near_src.append(ia[cross])
        near_dst.append(ib[cross])
    src, dst = np.concatenate(src), np.concatenate(dst)
    n1, lab = connected_components(
        csr_matrix((np.ones(len(src), np.int8), (src, dst)), shape=(n_pts, n_pts)),
        directed=False)
    # Merge adjacent regions of similar mean colour.
    ns, nd = np.concatenate(near_src), np.concatenate(near_dst)
    pts = sub[m]
    counts = np.bincount(lab, minlength=n1).astype(np.float32)
    if len(ns):
        la, lb = lab[ns], lab[nd]
        diff = la != lb
        la, lb = la[diff], lb[diff]
        if len(la):
            mean_rgb = np.stack([np.bincount(lab, pts[:, 3 + k], n1) for k in range(3)],
                                axis=1) / counts[:, None]
            dc = mean_rgb[la] - mean_rgb[lb]
            ok = np.einsum("nk,nk->n", dc, dc) <= cfg.region_color_threshold ** 2
            if ok.any():
                _, merged = connected_components(
                    csr_matrix((np.ones(int(ok.sum()), np.int8), (la[ok], lb[ok])),
                               shape=(n1, n1)), directed=False)
                lab = merged[lab]
                n1 = int(lab.max()) + 1
                counts = np.bincount(lab, minlength=n1)
    keep = (counts >= cfg.min_cluster_size) & (counts <= cfg.max_cluster_size)
    remap = np.full(n1, -1, np.int64)
    remap[keep] = np.arange(int(keep.sum()))
    labels = remap[lab]
    # Flat indices in the full grid.
    rr, cc = np.nonzero(m)
    pixels = (rr + r0) * W + (cc + c0)
    return pixels, labels, int(keep.sum())


# --------------------------------------------------------------------------
# Shape fits (robust Gauss-Newton with known size)
def _trim_weights(res: np.ndarray, floor: float = 0.0015) -> np.ndarray:
    """0/1 weights keeping residuals within 2.5 robust sigmas (sigma from the mean
    absolute residual of the points within 3 times it, cheaper than a median)."""
    a = np.abs(res)
    s = 1.2533 * float(a.mean())
    s = max(1.2533 * float(a[a <= 3 * s].mean()) if np.any(a <= 3 * s) else s, floor)
    return (a <= 2.5 * s).astype(float)


def fit_sphere(P: np.ndarray, radius: float, iterations: int = 12
               ) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre (3,), its covariance (3, 3) and trimmed RMS [m] of a sphere of known radius.

    Starts from the centroid pushed one radius away from the camera (the
    visible cap faces the camera at the origin of C).
    """
    m = P.mean(axis=0)
    c = m + radius * 0.7 * m / max(np.linalg.norm(m), 1e-9)
    w = np.ones(len(P))
    for _ in range(iterations):
        d = P - c
        dist = np.linalg.norm(d, axis=1)
        res = dist - radius
        w = _trim_weights(res)
        J = -d / np.maximum(dist, 1e-9)[:, None]
        JW = J * w[:, None]
        step = np.linalg.lstsq(JW.T @ J + 1e-9 * np.eye(3), -JW.T @ res, rcond=None)[0]
        c = c + step
        if np.linalg.norm(step) < 2e-5:
            break
    d = P - c
    dist = np.linalg.norm(d, axis=1)
    res = dist - radius
    w = _trim_weights(res)
    rms = float(np.sqrt(np.sum(w * res ** 2) / max(w.sum(), 1)))
    J = -d / np.maximum(dist, 1e-9)[:, None]
    JtJ = (J * w[:, None]).T @ J
    cov = max(rms, 1e-4) ** 2 * np.linalg.pinv(JtJ)
    return c, cov, rms


def fit_sphere_free(P: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic sphere fit (centre, radius), for the roundness check."""
    A = np.column_stack([2 * P, np.ones(len(P))])
    b = np.einsum("nk,nk->n", P, P)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:3]
    r2 = sol[3] + c @ c
    return c, float(math.sqrt(r2)) if r2 > 0 else math.nan


def _cross(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross is slow for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = (1.0, 0.0, 0.0) if abs(a[0]) < 0.9 else (0.0, 1.0, 0.0)
    e1 = _cross(a, t)
    e1 /= math.sqrt(e1 @ e1)
    return e1, _cross(a, e1)


def _cyl_residual(P, c, a, r):
    d = P - c
    radial = d - np.outer(d @ a, a)
    return np.linalg.norm(radial, axis=1) - r


def fit_cylinder(P: np.ndarray, radius: float, axis0: np.ndarray, *, mode: str,
                 up: np.ndarray, iterations: int = 10):
    """Axis point c (3,) and unit axis a (3,) of a cylinder of known radius, trimmed RMS [m].

    ``mode``: "up" or "free" (two axis angles free, from ``axis0``) or
    "horizontal" (the axis kept perpendicular to ``up``, one angle free).
    Residual: distance from the axis minus the radius; analytic Jacobian
    (d r / d c = -u, d r / d a = -(d.a) u for the unit radial u).
    Returns (c, a, rms, inlier mask).
    """
    a = axis0 / np.linalg.norm(axis0)
    m = P.mean(axis=0)
    view = m / max(np.linalg.norm(m), 1e-9)
    push = view - (view @ a) * a
    c = m + radius * 0.7 * push / max(np.linalg.norm(push), 1e-9)
    for _ in range(iterations):
        e1, e2 = _perp_basis(a)
        dirs = [_cross(up, a)] if mode == "horizontal" else [e1, e2]
        d = P - c
        t = d @ a
        radial = d - t[:, None] * a
        rn = np.maximum(np.linalg.norm(radial, axis=1), 1e-9)
        u = radial / rn[:, None]
        res = rn - radius
        w = _trim_weights(res)
        J = np.column_stack([-(u @ e1), -(u @ e2)] + [-t * (u @ e) for e in dirs])
        JW = J * w[:, None]
        step = np.linalg.solve(JW.T @ J + 1e-9 * np.eye(J.shape[1]), -JW.T @ res)
        step[2:] = np.clip(step[2:], -0.3, 0.3)
        c = c + step[0] * e1 + step[1] * e2
        a = a + sum(step[2 + i] * dirs[i] for i in range(len(dirs)))
        a /= np.linalg.norm(a)
        if np.linalg.norm(step) < 2e-5:
            break
    res = _cyl_residual(P, c, a, radius)
    w = _trim_weights(res)
    rms = float(np.sqrt(np.sum(w * res ** 2) / max(w.sum(), 1)))
    return c, a, rms, w > 0


def _locate_cylinder(P, kc: KindConfig, up: np.ndarray):
    """Centre, covariance, rms, axis and elongation of a cylinder target."""
    if kc.axis == "up":
        axis0 = up
    else:
        m = P.mean(axis=0)
        v = m / np.linalg.norm(m)
        axis0 = v - (v @ up) * up  # horizontal, pointing away from the camera
        if kc.axis == "free":
            evals, evecs = np.linalg.eigh(np.cov((P - m).T))
            axis0 = evecs[:, 2]
    c, a, rms, inl = fit_cylinder(P, kc.radius_m, axis0, mode=kc.axis, up=up)
    if kc.axis == "up":
        a = a if a @ up >= 0 else -a  # a points up
    elif a @ P.mean(axis=0) < 0:
        a = -a  # a points away from the camera
    Q = P[inl] if inl.sum() >= 5 else P
    t = (Q - c) @ a
    t_lo, t_hi = np.percentile(t, [2, 98])
    extent = t_hi - t_lo
    radial = Q - c - np.outer(t, a)
    e1, e2 = _perp_basis(a)
    across = max(np.ptp(radial @ e1), np.ptp(radial @ e2)) if len(Q) else 0.0
    view_dot = abs(a @ (c / np.linalg.norm(c)))
    if extent >= 0.85 * kc.length_m:
        t_c = 0.5 * (t_lo + t_hi)
    elif kc.axis == "up" and (-(c + t_hi * a)) @ a > 0:
        t_c = t_hi - 0.5 * kc.length_m  # the camera sees the top cap: the top end is whole
    elif view_dot >= 0.5:
        t_c = t_hi - 0.5 * kc.length_m  # along the view: the far end is the one seen whole
    else:
        t_c = 0.5 * (t_lo + t_hi)
    centre = c + t_c * a
    n = max(len(Q), 1)
    sigma_ax = max(kc.length_m * 0.15, rms)
    e1, e2 = _perp_basis(a)
    cov = (max(rms, 1e-3) ** 2 * 4.0 / n) * (np.outer(e1, e1) + np.outer(e2, e2)) + (
        sigma_ax ** 2 / max(1.0, n / 10.0)) * np.outer(a, a)
    elongation = extent / max(across, 1e-6)
    return centre, cov, rms, a, elongation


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
    mask = crop_mask(cloud, cfg)
    up = np.asarray(cfg.up_C, float)
    if X_AC is not None:
        up = X_AC.rotation().inverse() @ UP_A
    up = up / np.linalg.norm(up)
    if robot is not None and q is not None and X_AC is not None and mask.any():
        q = np.asarray(q, float)
        if q.shape == (5,) and np.all(np.isfinite(q)):
            seg, radii = robot_capsules_C(q, robot, X_AC, cfg)
            flat = np.flatnonzero(mask)
            inside = self_mask(cloud.reshape(-1, 6)[flat, :3], seg.astype(np.float32), radii)
            mask.flat[flat[inside]] = False
        else:
            log.warning("joint angles %s are not 5 finite numbers; self-removal skipped", q)
    pixels, labels, n = region_grow(cloud, mask, cfg)
    if n == 0:
        return []
    kept = labels >= 0
    pixels, labels = pixels[kept], labels[kept]
    pts = cloud.reshape(-1, 6)[pixels]
    pts[:, 3:] = np.nan_to_num(np.clip(pts[:, 3:], 0, 255))
    hsv = rgb_to_hsv(pts[:, 3:])
    counts = np.bincount(labels, minlength=n)
    targets: list[Target] = []
    kinds = list(cfg.kinds)
    fractions = np.stack([np.bincount(labels, in_hsv_range(hsv, cfg.kind_config[k]), n)
                          for k in kinds], axis=1) / counts[:, None]
    best = np.argmax(fractions, axis=1)
    order = np.argsort(labels, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)])
    for region in np.flatnonzero(fractions[np.arange(n), best] >= cfg.min_color_fraction):
        kind = kinds[best[region]]
        kc = cfg.kind_config[kind]
        if counts[region] < kc.min_points:
            continue
        P = pts[order[starts[region]:starts[region + 1]], :3].astype(float)
        t = _locate(P, kind, kc, up, float(fractions[region, best[region]]),
                    cfg.max_fit_points)
        if t is not None:
            targets.append(t)
    return targets


def _locate(P: np.ndarray, kind: str, kc: KindConfig, up: np.ndarray,
            fraction: float, max_fit_points: int = 300) -> Target | None:
    extent = float(np.max(np.ptp(P, axis=0)))
    centroid = P.mean(axis=0)
    if len(P) > max_fit_points:  # the fit needs a few hundred points, not thousands
        P = P[np.linspace(0, len(P) - 1, max_fit_points).astype(np.intp)]
    if extent > kc.max_extent_m:
        log.debug("%s candidate of %d points rejected: extent %.3f m > %.3f m", kind, len(P),
                  extent, kc.max_extent_m)
        return None
    if kc.shape == "sphere":
        _, r_free = fit_sphere_free(P)
        c, cov, rms = fit_sphere(P, kc.radius_m)
        if not (abs(r_free - kc.radius_m) <= kc.radius_tolerance * kc.radius_m):
            log.debug("%s candidate rejected: free radius %.4f m vs %.4f m", kind, r_free,
                      kc.radius_m)
            return None
        if rms > kc.max_fit_rms_m:
            log.debug("%s candidate rejected: sphere fit rms %.4f m", kind, rms)
            return None
        return Target(kind, c, cov, len(P), fraction, centroid, rms, r_free)
    c, cov, rms, axis, elongation = _locate_cylinder(P, kc, up)
    if rms > kc.max_fit_rms_m:
        log.debug("%s candidate rejected: cylinder fit rms %.4f m", kind, rms)
        return None
    if elongation < kc.min_elongation:
        log.debug("%s candidate rejected: elongation %.2f < %.2f", kind, elongation,
                  kc.min_elongation)
        return None
    if kc.axis == "up" and abs(axis @ up) < math.cos(math.radians(kc.max_axis_angle_deg)):
        log.debug("%s candidate rejected: axis %.0f deg from vertical", kind,
                  math.degrees(math.acos(min(1.0, abs(axis @ up)))))
        return None
    return Target(kind, c, cov, len(P), fraction, centroid, rms, math.nan, axis)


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
