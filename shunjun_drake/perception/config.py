"""Detector parameters: the colour and shape of every target kind, and the pipeline's thresholds.

``DetectorConfig`` (with its ``validate``) and ``KindConfig`` are plain
dataclasses, loaded from YAML by ``load_detector_config``. The default kinds
take their sizes from the opponent model (shunjun_drake.scene), so the
detector fits the shapes the scene draws.
"""

from dataclasses import dataclass, field

import numpy as np

from shunjun_drake.config import YamlText, check, load_yaml, spec, yaml_file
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


#: The largest colour distance in 0-255 RGB units (black to white), bound of the colour gates.
_RGB_MAX = 442.0


@dataclass
class KindConfig:
    """Colour range and shape family of one target kind.

    A kind is a colour and a family of shapes (``shapes``), not one size: with
    ``free_size`` (the default) the radius and length are estimated, within
    [radius_min_m, radius_max_m] and [length_min_m, length_max_m], and the
    known size (``radius_m``, ``length_m``) is only a prior, of standard
    deviation ``size_sigma_m``: it settles what the points leave free (the
    length of a kote whose far end is hidden, a box's hidden depth is its
    width). A box is upright (edges along the world vertical) with a square
    section across its axis: ``radius_m`` is its half width.

    Bounds: sizes within a metre (targets are a few cm), RMS gates within 10 cm.
    """
    # HSV hue range [deg]; hue_min_deg > hue_max_deg wraps through 0 (red).
    hue_min_deg: float = field(default=0.0, metadata=spec(0, 360, "deg"))
    hue_max_deg: float = field(default=360.0, metadata=spec(0, 360, "deg"))
    # Minimum saturation and value, in [0, 1].
    saturation_min: float = field(default=0.45, metadata=spec(0, 1))
    value_min: float = field(default=0.12, metadata=spec(0, 1))
    # Shape to fit: "sphere" or "cylinder" (the prior's shape).
    shape: str = field(default="sphere", metadata=spec(choices=("sphere", "cylinder")))
    # The kind's shape family: the shapes tried, the best fit kept (empty: [shape]).
    # A curved plate fits as a cylinder (its centre: the centre of curvature).
    shapes: list[str] = field(default_factory=list,
                              metadata=spec(choices=("sphere", "cylinder", "box")))
    # Estimate the size (else radius_m and length_m are known, as the marker's).
    free_size: bool = True
    # The sizes the estimate may take [m] (min at most max; the documented ranges
    # plus a margin for the estimate's error).
    radius_min_m: float = field(default=0.025, metadata=spec(0, 1, "m"))
    radius_max_m: float = field(default=0.08, metadata=spec(0, 1, "m"))
    length_min_m: float = field(default=0.0, metadata=spec(0, 1, "m"))
    length_max_m: float = field(default=0.0, metadata=spec(0, 1, "m"))
    # Standard deviation of the size prior [m] (large: a hint; a survey's profile
    # narrows it to the measured sizes).
    size_sigma_m: float = field(default=0.01, metadata=spec(0, 1, "m", lo_open=True))
    # An estimate within snap_m of the known radius (and within 3 snap_m of the
    # known length -- for a horizontal kind, whose far end may hide, up to 30 %
    # below it --, for the kind's own shape) is taken as the known size:
    # the prior's own opponent is then located as well as with its size given (0: off).
    snap_m: float = field(default=0.004, metadata=spec(0, 0.1, "m"))
    # Known radius [m] (sphere or cylinder; default the men's); length along the
    # axis [m] (cylinder, > 0 there: a cross check).
    radius_m: float = field(default=MEN_RADIUS_M, metadata=spec(0, 1, "m", lo_open=True))
    length_m: float = field(default=0.0, metadata=spec(0, 1, "m"))
    # Cylinder axis prior: "up" (the world vertical), "horizontal" or "free".
    axis: str = field(default="up", metadata=spec(choices=("up", "horizontal", "free")))
    # Largest angle between the fitted and the prior axis [deg]: from the
    # vertical ("up"), or from the viewing direction ("horizontal").
    max_axis_angle_deg: float = field(default=30.0, metadata=spec(0, 180, "deg"))
    # A "horizontal" axis may dip (or rise) this much [deg] (a kote on a forearm
    # sloping down to the hands; 0: it stays horizontal).
    max_tilt_deg: float = field(default=0.0, metadata=spec(0, 90, "deg"))
    # Largest trimmed RMS distance of points from the fitted shape [m].
    max_fit_rms_m: float = field(default=0.004, metadata=spec(0, 0.1, "m", lo_open=True))
    # Sphere: the free-radius fit must lie within this fraction of radius_m.
    radius_tolerance: float = field(default=0.35, metadata=spec(0, 10))
    # Cylinder: smallest visible extent along the axis / across it ("do is long";
    # occlusion by the opponent's own shinai can cut it to about 1).
    min_elongation: float = field(default=0.0, metadata=spec(0, 100))
    # Cylinder: reject a region that a free sphere fits better than this
    # factor times the cylinder's RMS (a ball is round, a cylinder straight
    # along its axis); 0 = off.
    round_ratio: float = field(default=0.0, metadata=spec(0, 100))
    # Largest trimmed RMS of the fit in units of the camera's depth noise at the
    # target's distance (DetectorConfig's noise model; 0: off). A men's sphere
    # fit sits within ~1.1 of it, a box's within ~1.5 or more.
    max_fit_sigmas: float = field(default=0.0, metadata=spec(0, 100))
    # Look-alike shapes: a region that one of these (an upright box or cylinder
    # of any size) fits `not_ratio` times better than the kind's own shape is
    # not of the kind (a red box is not a men).
    not_shapes: list[str] = field(default_factory=list, metadata=spec(choices=("cylinder", "box")))
    not_ratio: float = field(default=1.3, metadata=spec(1, 100))
    # Sphere: largest trimmed RMS of the free-radius sphere fit [m] (a box's
    # faces and edges do not lie on a sphere).
    max_free_rms_m: float = field(default=0.005, metadata=spec(0, 0.1, "m", lo_open=True))
    # Largest visible extent of the region [m] (rejects big look-alikes).
    max_extent_m: float = field(default=0.2, metadata=spec(0, 10, "m", lo_open=True))
    # Fewest points the region needs to count as this kind.
    min_points: int = field(default=25, metadata=spec(1, 10**7))

    def cross_checks(self):
        if self.shape == "cylinder" and not self.length_m > 0:
            yield "length_m", "a cylinder needs length_m > 0"
        if self.radius_min_m > self.radius_max_m:
            yield "radius_min_m", f"need at most radius_max_m ({self.radius_max_m}) [m]"
        if self.length_min_m > self.length_max_m:
            yield "length_min_m", f"need at most length_max_m ({self.length_max_m}) [m]"
        if "sphere" in self.family() and len(self.family()) > 1:
            yield "shapes", "a sphere kind has no other shapes (a ball is not a cylinder)"

    def family(self) -> list[str]:
        """The shapes this kind may take."""
        return list(self.shapes) or [self.shape]


def _default_kinds() -> dict[str, KindConfig]:
    """Any opponent's targets (scene/family.py's ranges) and the calibration marker.

    Found with no configuration (documented ranges; the gates add a margin for
    the estimates' error): men a sphere of radius 30-70 mm; kote a cylinder
    (radius 15-40 mm, i.e. 30-80 mm across) or a square box (half width
    15-40 mm), 30-80 mm long, axis toward us, level or dipping up to 40 deg;
    do an upright
    cylinder, a square box or a curved plate, radius 30-80 mm, 60-200 mm long.
    The priors are the shipped opponent's sizes (scene). Hue ranges around the
    rule colours (red men, yellow kote, blue do, green marker). Look-alikes
    are rejected by shape: a men must be round (a free sphere's RMS), a kote or
    do straight (a ball that a free sphere fits better than the cylinder or
    box is not one), every estimated size within its range, each region within
    ``max_extent_m`` (the largest member's extent plus a margin). The kote,
    the smallest target and cut in two by the tsuba, gets fewer points, a
    wider axis cone and a looser RMS, the marker (its size known) fewer
    points still; the gates were tuned on the frames of benchmarks/perception.py
    and benchmarks/opponents.py.
    """
    return {
        "men": KindConfig(hue_min_deg=340, hue_max_deg=12, shape="sphere", radius_m=MEN_RADIUS_M,
                          radius_min_m=0.025, radius_max_m=0.08, max_extent_m=0.18,
                          max_fit_sigmas=1.3, not_shapes=["box", "cylinder"]),
        "kote": KindConfig(hue_min_deg=38, hue_max_deg=72, shape="cylinder",
                           shapes=["cylinder", "box"], radius_m=KOTE_RADIUS_M,
                           length_m=KOTE_LENGTH_M, radius_min_m=0.012, radius_max_m=0.045,
                           length_min_m=0.02, length_max_m=0.1, axis="horizontal",
                           max_extent_m=0.16, max_axis_angle_deg=45.0, max_tilt_deg=40.0,
                           max_fit_rms_m=0.006,
                           round_ratio=1.3, min_points=15),
        "do": KindConfig(hue_min_deg=200, hue_max_deg=250, shape="cylinder",
                         shapes=["cylinder", "box"], radius_m=DO_RADIUS_M, length_m=DO_LENGTH_M,
                         radius_min_m=0.025, radius_max_m=0.09, length_min_m=0.045,
                         length_max_m=0.23, axis="up", round_ratio=1.3, max_extent_m=0.32),
        # The scene's calibration marker (scene/models.py writes its radius unnamed).
        "marker": KindConfig(hue_min_deg=95, hue_max_deg=165, shape="sphere", radius_m=0.015,
                             free_size=False, max_extent_m=0.045, min_points=8),
    }


def _seed_up_C() -> list[float]:
    """World up in C for the seed camera pose."""
    return [float(v) for v in seed_X_AC().rotation().inverse() @ UP_A]


@dataclass
class DetectorConfig:
    """Parameters of detect_targets (SI units; colours in 0-255 RGB units).

    Bounds: distances within 20 m (the camera sees a few metres), neighbour
    gaps within 1 m, colour gates within the largest RGB distance.
    """
    # Keep points whose distance from the camera is in [min, max] [m] (min < max).
    min_distance_m: float = field(default=0.15, metadata=spec(0, 20, "m"))
    max_distance_m: float = field(default=1.2, metadata=spec(0, 20, "m"))
    # Optional workspace box in C, [x, y, z] min and max [m] (empty: none; both or neither).
    workspace_min_C: list[float] = field(default_factory=list,
                                         metadata=spec(-20, 20, "m", n=(0, 3)))
    workspace_max_C: list[float] = field(default_factory=list,
                                         metadata=spec(-20, 20, "m", n=(0, 3)))
    # Self-removal: capsule radii around the arm's links and the shinai, plus
    # a margin for the model's error [m]. Used when joint angles and X_AC are given.
    arm_radius_m: float = field(default=0.035, metadata=spec(0, 1, "m"))
    shinai_radius_m: float = field(default=0.045, metadata=spec(0, 1, "m"))
    self_margin_m: float = field(default=0.01, metadata=spec(0, 1, "m"))
    # Region growing: neighbour point distance [m], point colour distance
    # [RGB units], region mean colour distance for merging [RGB units].
    distance_threshold_m: float = field(default=0.012, metadata=spec(0, 1, "m", lo_open=True))
    point_color_threshold: float = field(default=30.0,
                                         metadata=spec(0, _RGB_MAX, lo_open=True))
    region_color_threshold: float = field(default=25.0,
                                          metadata=spec(0, _RGB_MAX, lo_open=True))
    # Region size limits [points] (min at most max).
    min_cluster_size: int = field(default=8, metadata=spec(1, 10**7))
    max_cluster_size: int = field(default=30000, metadata=spec(1, 10**7))
    # Join neighbours (and merge regions) only within one HSV colour class.
    join_same_hsv_class: bool = True
    # The seed's rule: fraction of a region's points in the kind's HSV range.
    min_color_fraction: float = field(default=0.6, metadata=spec(0, 1, lo_open=True))
    # Most points a shape fit uses (evenly subsampled beyond; a sphere needs 4).
    max_fit_points: int = field(default=150, metadata=spec(4, 10**6))
    # Kinds to report (each with an entry in kind_config), and the colour and shape of every kind.
    kinds: list[str] = field(default_factory=lambda: ["men", "kote", "do"])
    kind_config: dict[str, KindConfig] = field(default_factory=_default_kinds)
    # The camera's depth noise, sigma(d) = floor + quadratic * d^2 at distance d
    # [m] (the DS325-like SimCamera's defaults), the unit of the kinds' max_fit_sigmas.
    noise_floor_m: float = field(default=0.001, metadata=spec(0, 0.1, "m", lo_open=True))
    noise_quadratic_m_per_m2: float = field(default=0.003, metadata=spec(0, 0.1, "m/m^2"))
    # World up in C when no X_AC estimate is given (default: the seed camera's); not zero.
    up_C: list[float] = field(default_factory=_seed_up_C, metadata=spec(-1e3, 1e3, n=3))

    def cross_checks(self):
        if self.min_distance_m >= self.max_distance_m:
            yield "min_distance_m", f"need min_distance_m < max_distance_m ({self.max_distance_m}) [m]"
        if len(self.workspace_min_C) != len(self.workspace_max_C):
            yield "workspace_max_C", (f"workspace_min_C and workspace_max_C must both be empty "
                                      f"or 3 numbers [m], got {self.workspace_min_C}")
        if self.min_cluster_size > self.max_cluster_size:
            yield "min_cluster_size", f"need at most max_cluster_size ({self.max_cluster_size})"
        for i, k in enumerate(self.kinds):
            if k not in self.kind_config:
                yield f"kinds[{i}]", (f"kind `{k}` has no entry in kind_config; known kinds are "
                                      f"{sorted(self.kind_config)}")
        if not np.linalg.norm(self.up_C) > 0:
            yield "up_C", "must be a non-zero 3-vector"

    def validate(self, source: str = "DetectorConfig") -> "DetectorConfig":
        """Self, or ConfigError naming ``source`` and the first bad field."""
        return check(self, source, fix="Fix that value in the detector config.")


def load_detector_config(filename=None, *, data: str | None = None) -> DetectorConfig:
    """DetectorConfig from YAML (file or string), checked by config.load_yaml."""
    if filename is not None:
        doc = yaml_file(filename, "detector config")
    else:
        doc = YamlText(data or "")
    return load_yaml(DetectorConfig, doc, defaults=DetectorConfig(),
                     fix="Fix that value in the detector config.")
