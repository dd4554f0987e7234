"""Target detection in an organized RGB point cloud: the pipeline and the TargetDetector system.

API: ``detect_targets(cloud, config=None, *, robot=None, q=None, X_AC=None) -> list[Target]``
(pure), and the ``TargetDetector`` LeafSystem around it (``TargetDetector.AddToBuilder``
wires it to a station). ``Target``: ``kind`` (men | kote | do | marker), ``position_C``
(3,) [m] -- the object's centre, not its visible surface --, ``covariance`` (3, 3)
[m^2], ``point_count``, ``color_fraction``, plus ``centroid_C``, ``fit_rms_m``,
``radius_m`` (free-radius estimate, spheres) and ``axis_C`` (cylinders).
``DetectorConfig(kinds=["marker"])`` finds the calibration marker (the green
15 mm sphere on the shinai tip) with the same pipeline. The system's second
output, ``obstacles_C``, is everything else the frame shows of the opponent, as
boxes (obstacles.py: ``find_obstacles``).

The pipeline (steps 1-4 in segmentation.py, the fits of step 6 in fits.py,
the parameters in config.py):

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
kernels.py, compiled on the first call of a process that has no
cached machine code (about 15 s on two busy cores; ``cache=True`` keeps it in
``__pycache__`` for the next process, which loads it in ~0.5 s). Time detection
after a warm-up call.

Cloud convention (shunjun_drake.camera): float array (H, W, 6) of x, y, z [m] in the
camera frame C, then r, g, b in 0..255; invalid points have NaN coordinates.
"""


import logging
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.primitives import ConstantValueSource

from shunjun_drake.geometry import ObstacleSet
from shunjun_drake.perception import kernels as _kernels
from shunjun_drake.perception.config import UP_A, DetectorConfig, KindConfig
from shunjun_drake.perception.fits import (
    axis_circle,
    fit_sphere,
    free_sphere_rms,
    perp_basis,
    refine_capped_cylinder,
    robust_range,
)
from shunjun_drake.perception.obstacles import ObstacleConfig, find_obstacles
from shunjun_drake.perception.segmentation import (
    check_cloud,
    crop_classify,
    grow_regions,
    robot_capsules_C,
    self_mask,
)

log = logging.getLogger(__name__)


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
    idx, cls = crop_classify(cloud, cfg)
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
    """The Target of one candidate region's points P (N, 3) in C, or None if a shape gate fails.

    The cheap features first (extent, then the free sphere on every point),
    the iterative fit on at most ``max_fit_points`` points; every rejection is
    logged at DEBUG with the failing feature.
    """
    count = len(P)
    lo, hi, centroid = _kernels.bounds_mean(P)
    extent = float(np.max(hi - lo))
    if extent > kc.max_extent_m:  # the cheapest feature first
        log.debug("%s candidate of %d points rejected: extent %.3f m > %.3f m", kind, count,
                  extent, kc.max_extent_m)
        return None
    # Shape features on every point (one linear solve); the iterative fits
    # need a hundred or two points, not thousands.
    c_free, r_free, rms_free = free_sphere_rms(P)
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
        # Loose bounds (radius within 0.6-1.6 of the known one, RMS within 1.2
        # times the fit's limit): this only screens out round look-alikes.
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
    # The visible half of the lateral surface has its centroid 2/pi (~0.64)
    # radius in front of the axis.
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
    t_lo, t_hi = robust_range(t)
    view_dot = abs(a0 @ v)
    if t_hi - t_lo >= 0.85 * kc.length_m:  # the whole length shows (less the 2 % trims)
        t_c = 0.5 * (t_lo + t_hi)
    elif kc.axis == "up" and (-(c0 + t_hi * a0)) @ a0 > 0:
        t_c = t_hi - 0.5 * kc.length_m  # the camera sees the top cap
    elif view_dot >= 0.5:  # seen along its axis (within 60 deg): the near cap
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
    e1, e2 = perp_basis(a)
    lo, hi = robust_range(t)
    extent = float(hi - lo)
    across = max(np.ptp(radial @ e1), np.ptp(radial @ e2), 1e-6)
    # A heuristic covariance: across the axis 2 rms / sqrt(n) (rms at least
    # 1 mm); along it max(15 % of the length, rms) / sqrt(n / 10), as the
    # axial position rests on the few cap and end points.
    n = max(len(P), 1)
    sigma_ax = max(kc.length_m * 0.15, rms)
    cov = (max(rms, 1e-3) ** 2 * 4.0 / n) * (np.outer(e1, e1) + np.outer(e2, e2)) + (
        sigma_ax ** 2 / max(1.0, n / 10.0)) * np.outer(a, a)
    return centre, cov, rms, a, extent / across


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
        - obstacles_C

    ``point_cloud_C``: AbstractValue ndarray (H, W, 6) (shunjun_drake.camera).
    ``position_measured``: servo angles [rad] (5); with ``X_AC`` (AbstractValue
    RigidTransform, the controller's camera pose estimate in A) it enables
    self-removal of our arm. ``targets_C``: AbstractValue list[Target].
    ``obstacles_C``: AbstractValue ObstacleSet (shunjun_drake.geometry) of the
    frame's non-target clusters as boxes in C (obstacles.py, after the targets).
    A malformed cloud gives an empty list (and an unmeasured ObstacleSet) and a
    logged error, never an exception.
    """

    def __init__(self, config: DetectorConfig | None = None, *, robot=None,
                 obstacle_config: ObstacleConfig | None = None):
        super().__init__()
        self._cfg = (config or DetectorConfig()).validate()
        self._obstacle_cfg = (obstacle_config or ObstacleConfig()).validate()
        self._robot = robot
        self._cloud = self.DeclareAbstractInputPort(
            "point_cloud_C", AbstractValue.Make(np.zeros((1, 1, 6), np.float32)))
        self._q = self.DeclareVectorInputPort("position_measured", 5)
        self._X_AC = self.DeclareAbstractInputPort("X_AC", AbstractValue.Make(RigidTransform()))
        self._targets = self.DeclareAbstractOutputPort("targets_C", lambda: AbstractValue.Make([]),
                                                       self._calc_targets)
        self.DeclareAbstractOutputPort("obstacles_C", lambda: AbstractValue.Make(ObstacleSet()),
                                       self._calc_obstacles)

    @property
    def config(self) -> DetectorConfig:
        return self._cfg

    @staticmethod
    def AddToBuilder(builder, station, *, config: DetectorConfig | None = None, robot=None,
                     X_AC: RigidTransform | None = None, name: str = "target_detector"
                     ) -> "TargetDetector":
        """Add a detector wired to ``station``'s ``point_cloud_C`` (and, given ``robot``,
        its ``position_measured`` plus a constant ``X_AC`` estimate for self-removal).

        Leaves ``X_AC`` unconnected when it is None, so a calibration system can
        feed it; returns the detector (its ``targets_C`` is for the caller to wire).
        """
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

    def _calc_obstacles(self, context, output):
        try:
            q = self._q.Eval(context) if self._q.HasValue(context) else None
            X_AC = self._X_AC.Eval(context) if self._X_AC.HasValue(context) else None
            cloud = self._cloud.Eval(context)
            obstacles = find_obstacles(cloud, self._targets.Eval(context), self._cfg,
                                       self._obstacle_cfg, robot=self._robot, q=q, X_AC=X_AC,
                                       time_s=context.get_time())
        except Exception as e:  # keep the diagram running
            log.error("obstacle detection at t=%.3f s failed: %s", context.get_time(), e)
            obstacles = ObstacleSet(time_s=context.get_time())
        output.set_value(obstacles)
