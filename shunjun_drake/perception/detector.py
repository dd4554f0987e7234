"""Target detection in an organized RGB point cloud: the pipeline and the TargetDetector system.

API: ``detect_targets(cloud, config=None, *, robot=None, q=None, X_AC=None) -> list[Target]``
(pure), and the ``TargetDetector`` LeafSystem around it (``TargetDetector.AddToBuilder``
wires it to a station). ``Target``: ``kind`` (men | kote | do | marker), ``position_C``
(3,) [m] -- the object's centre, not its visible surface --, ``covariance`` (3, 3)
[m^2], ``point_count``, ``color_fraction``, plus ``centroid_C``, ``fit_rms_m``,
``shape`` (sphere | cylinder | box), the estimated ``radius_m`` (a box's half
width) and ``length_m``, and ``axis_C`` (cylinders and boxes).
``DetectorConfig(kinds=["marker"])`` finds the calibration marker (the green
15 mm sphere on the shinai tip) with the same pipeline. The system's second
output, ``obstacles_C``, is everything else the frame shows of the opponent, as
boxes (obstacles.py: ``find_obstacles``).

The pipeline (steps 1-4 in segmentation.py, step 6 in locate.py with the fits
of fits.py and shape_kernels.py, the parameters in config.py):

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
   Regions of one kind whose centroids lie within the kind's largest size and
   whose boxes lie within ``MERGE_GAP_M`` merge (the kote seen on both sides
   of its tsuba); a merged group that fits no shape is tried piece by piece.
6. **Position, shape and size** (locate.py): a kind is a colour and a family
   of shapes, its size estimated (the known size only a prior): men a sphere
   (Gauss-Newton on |p - c| - r, the radius fitted too), kote and do a capped
   cylinder (Levenberg-Marquardt on the signed distance, so a visible cap
   fixes the centre along the axis) or an upright box with a square section
   (a curved-plate do fits as a cylinder: its centre is its centre of
   curvature), the better fit kept -- which removes the ~3 cm bias of the
   visible-surface centroid toward the camera. A length is held at the
   visible extent (no surface shows where an object ends) -- a level or
   dipping kote's measured along its fitted axis, from the near face the fit
   places to the points' far end, its box's dip fitted too --, or at the
   prior when seen end-on (one face: the centre half the prior's length
   behind it) or cut by the image's border. Shape features reject
   look-alikes: extent, the free sphere's radius, RMS and silhouette (men is
   round: a red box is not), a ball fitting a free sphere better than the
   cylinder or box (kote and do are straight), every size within its range,
   the fit's RMS, elongation and the axis direction.

Bad input: NaN/inf points are ignored; an empty or all-invalid frame gives
``[]``; a cloud that is not (H, W, 6) raises ``PerceptionError`` (the system
logs it and outputs ``[]``).

Speed: the per-pixel and per-point loops (crop and colour class, self-removal,
region growing, region statistics, the shape fits) are numba kernels in
kernels.py and shape_kernels.py, compiled on the first call of a process that has no
cached machine code (about 15 s on two busy cores; ``cache=True`` keeps it in
``__pycache__`` for the next process, which loads it in ~0.5 s). Time detection
after a warm-up call.

Cloud convention (shunjun_drake.camera): float array (H, W, 6) of x, y, z [m] in the
camera frame C, then r, g, b in 0..255; invalid points have NaN coordinates.
"""


import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.primitives import ConstantValueSource

from shunjun_drake.geometry import ObstacleSet
from shunjun_drake.perception import kernels as _kernels
from shunjun_drake.perception.config import UP_A, DetectorConfig, KindConfig
from shunjun_drake.perception.locate import Target, locate
from shunjun_drake.perception.obstacles import ObstacleConfig, find_obstacles
from shunjun_drake.perception.segmentation import (
    check_cloud,
    crop_classify,
    grow_regions,
    robot_capsules_C,
    self_mask,
)

log = logging.getLogger(__name__)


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
    noise = (cfg.noise_floor_m, cfg.noise_quadratic_m_per_m2)
    targets: list[Target] = []
    for kind, regions in groups.items():
        kc = cfg.kind_config[kind]
        size = _largest_size(kc)
        cents = {r[0]: xyz[order[starts[r[0]]:starts[r[0] + 1]]].mean(axis=0) for r in regions}
        boxes = {r: (box_lo[r], box_hi[r]) for r in cents}
        merged: list[list[int]] = []
        for r in sorted(cents, key=lambda r: -counts[r]):
            for g in merged:
                lo = np.minimum(boxes[r][0], np.min([boxes[x][0] for x in g], axis=0))
                hi = np.maximum(boxes[r][1], np.max([boxes[x][1] for x in g], axis=0))
                gap = np.max(np.maximum(boxes[r][0] - np.max([boxes[x][1] for x in g], axis=0),
                                        np.min([boxes[x][0] for x in g], axis=0) - boxes[r][1]))
                if (np.linalg.norm(cents[r] - cents[g[0]]) <= size and gap <= MERGE_GAP_M
                        and np.max(hi - lo) <= kc.max_extent_m):
                    g.append(r)
                    break
            else:
                merged.append([r])
        for g in merged:
            # A merged group that fits no shape may be two objects (a target and a
            # look-alike beside it): then each piece is tried alone.
            for piece in [g] + ([[r] for r in g] if len(g) > 1 else []):
                sel = np.concatenate([order[starts[r]:starts[r + 1]] for r in piece])
                if len(sel) < kc.min_points:
                    continue
                frac = float(sum(fractions[r, best[r]] * counts[r] for r in piece) / len(sel))
                row, col = np.divmod(idx[sel], W)
                clipped = bool(row.min() <= 1 or row.max() >= H - 2 or col.min() <= 1
                               or col.max() >= W - 2)
                t = locate(np.ascontiguousarray(xyz[sel], float), kind, kc, up, frac,
                           cfg.max_fit_points, clipped, noise)
                if t is not None:
                    targets.append(t)
                    if piece is g:
                        break
    return targets


#: Pieces of one kind merge only when their bounding boxes are this close [m] (an
#: occluder as wide as the opponent's shinai or tsuba splits a target; a look-alike
#: beside it stands further off).
MERGE_GAP_M = 0.03


def _largest_size(kc: KindConfig) -> float:
    """The largest extent an object of the kind may have [m] (pieces closer merge)."""
    if not kc.free_size:
        return max(2 * kc.radius_m, kc.length_m if kc.shape == "cylinder" else 0.0)
    return max(2 * kc.radius_max_m, kc.length_max_m)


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
