"""Detector parameters: the colour and shape of every target kind, and the pipeline's thresholds.

``DetectorConfig`` (with its ``validate``) and ``KindConfig`` are plain
dataclasses, loaded from YAML by ``load_detector_config``. The default kinds
take their sizes from the opponent model (shunjun_drake.scene), so the
detector fits the shapes the scene draws.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from shunjun_drake.errors import ConfigError
from shunjun_drake.scene import (
    DO_LENGTH_M,
    DO_RADIUS_M,
    KOTE_LENGTH_M,
    KOTE_RADIUS_M,
    MEN_RADIUS_M,
    seed_X_AC,
)

#: World up (W +z) in the arm frame A (x right, y down, z forward).
UP_A = np.array([0.0, -1.0, 0.0])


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
    # Known radius [m] (sphere or cylinder; default the men's); length along the
    # axis [m] (cylinder).
    radius_m: float = MEN_RADIUS_M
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
    """The shipped opponent's targets and the calibration marker.

    Sizes from the scene; hue ranges around the models' colours (red men,
    yellow kote, blue do, green marker). Each ``max_extent_m`` lies a little
    above the object's largest extent (men 9 cm, kote 7.4 cm and do 14.4 cm
    corner to corner, marker 3 cm), a margin for noise and edge pixels. The
    kote, the smallest target and cut in two by the tsuba, gets fewer points,
    a wider axis cone and a looser RMS, the marker fewer points still; these
    gates were tuned on the sim frames of benchmarks/perception.py.
    """
    return {
        "men": KindConfig(hue_min_deg=340, hue_max_deg=12, shape="sphere", radius_m=MEN_RADIUS_M,
                          max_extent_m=0.12),
        "kote": KindConfig(hue_min_deg=38, hue_max_deg=72, shape="cylinder",
                           radius_m=KOTE_RADIUS_M, length_m=KOTE_LENGTH_M, axis="horizontal",
                           max_extent_m=0.09, max_axis_angle_deg=45.0, max_fit_rms_m=0.006,
                           min_points=15),
        "do": KindConfig(hue_min_deg=200, hue_max_deg=250, shape="cylinder", radius_m=DO_RADIUS_M,
                         length_m=DO_LENGTH_M, axis="up", min_elongation=0.9, round_ratio=1.3,
                         max_extent_m=0.17),
        # The scene's calibration marker (scene/models.py writes its radius unnamed).
        "marker": KindConfig(hue_min_deg=95, hue_max_deg=165, shape="sphere", radius_m=0.015,
                             max_extent_m=0.045, min_points=8),
    }


def _seed_up_C() -> list[float]:
    """World up in C for the seed camera pose."""
    return [float(v) for v in seed_X_AC().rotation().inverse() @ UP_A]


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
    up_C: list[float] = field(default_factory=_seed_up_C)

    def validate(self, source: str = "DetectorConfig") -> "DetectorConfig":
        """Self, or ConfigError naming ``source`` and the first bad field."""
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


def load_detector_config(filename=None, *, data: str | None = None) -> DetectorConfig:
    """DetectorConfig from YAML (file or string), checked."""
    try:
        if filename is not None:
            cfg = yaml_load_typed(schema=DetectorConfig, filename=str(filename),
                                  defaults=DetectorConfig())
        else:
            cfg = yaml_load_typed(schema=DetectorConfig, data=data, defaults=DetectorConfig())
    except (RuntimeError, ValueError, TypeError) as e:
        raise ConfigError(f"detector config {filename or '<yaml>'}: {e}") from e
    return cfg.validate(str(filename or "<yaml>"))
