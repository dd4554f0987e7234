"""Scenario configuration of the camera backends (the CameraSource system is in camera/sources.py).

Pick one in a scenario file::

    camera: !NoCamera {}
    camera: !SimCamera {rate_hz: 30.0}
    camera: !ReplayCamera {folder: recordings/sim_3frames}

Every backend exports the same ports (camera/sources.py documents them).
"""


import math
from dataclasses import dataclass, field

from shunjun_drake.errors import ConfigError


@dataclass
class NoCamera:
    """No camera in the diagram (fast simulations, the real robot without perception)."""


@dataclass
class Distractor:
    """An extra, visual-only shape in the rendered scene (a look-alike that perception must reject).

    Registered straight in the SceneGraph (no body, no collision), so it can be
    added after the plant is finalized.
    """
    # Name of the geometry (unique in the scene).
    name: str = "distractor"
    # box | sphere | cylinder.
    kind: str = "box"
    # box: (x, y, z) [m]; sphere: (r,) [m]; cylinder: (r, length along its z) [m].
    size: list[float] = field(default_factory=lambda: [0.06, 0.06, 0.06])
    # Frame its pose is given in: "O" (the opponent's frame) or "W" (world).
    frame: str = "O"
    # Position [m] and roll-pitch-yaw [deg] in that frame.
    xyz_m: list[float] = field(default_factory=lambda: [0.05, 0.16, 0.30])
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Colour, red/green/blue/alpha in [0, 1].
    rgba: list[float] = field(default_factory=lambda: [0.85, 0.08, 0.08, 1.0])


@dataclass
class SimCamera:
    """Render the scene with Drake's RgbdSensor: a DS325-like ToF camera with its noise.

    The depth image and the colour image registered to it share the depth
    intrinsics (320x240, 74 deg horizontal field of view, square pixels); the
    separate colour camera (640x480, 63.2 deg) shares the optical centre (the
    real DS325's 2.5 cm colour-depth baseline is not modelled).
    """
    # Frame rate [Hz].
    rate_hz: float = 30.0
    # Depth image size [px].
    depth_width: int = 320
    depth_height: int = 240
    # Colour image size [px].
    color_width: int = 640
    color_height: int = 480
    # Horizontal field of view of the depth camera [deg] (DS325: about 74).
    depth_fov_x_deg: float = 74.0
    # Horizontal field of view of the colour camera [deg] (DS325: about 63.2).
    color_fov_x_deg: float = 63.2
    # Range in which the sensor returns depth [m] (DS325 close range: 0.15 to 1.0;
    # beyond max_depth_m there is no return).
    min_depth_m: float = 0.15
    max_depth_m: float = 1.5
    # Depth noise standard deviation: floor + quadratic term * z^2 [m], for a
    # bright surface facing the camera; it grows as 1/sqrt(confidence).
    noise_floor_m: float = 0.001
    noise_quadratic_m_per_m2: float = 0.003
    # Depth discontinuity (second difference across a pixel) that makes it an edge pixel [m].
    edge_threshold_m: float = 0.02
    # Probability that an edge pixel is a flying pixel (a depth between the
    # foreground and the background).
    flying_pixel_probability: float = 0.5
    # Returned amplitude of a white surface facing the camera at 1 m, relative
    # to the amplitude that gives full confidence.
    amplitude_at_1m: float = 1.2
    # Confidence below which there is no return (depth NaN) [0, 1].
    no_return_confidence: float = 0.03
    # Confidence below which the point cloud marks a point invalid (NaN) [0, 1].
    min_confidence: float = 0.15
    # Colour noise standard deviation [0-255 units].
    color_noise_std: float = 2.0
    # Extra visual-only shapes in the rendered scene (tests, benchmarks).
    distractors: list[Distractor] = field(default_factory=list)

    def validate(self, source: str = "camera") -> None:
        """Range checks beyond the YAML types; raises ConfigError naming the field."""
        checks = [
            ("rate_hz", 0.1 <= self.rate_hz <= 1000, "[0.1, 1000] Hz"),
            ("depth_width", 8 <= self.depth_width <= 4096, "[8, 4096] px"),
            ("depth_height", 8 <= self.depth_height <= 4096, "[8, 4096] px"),
            ("color_width", 8 <= self.color_width <= 8192, "[8, 8192] px"),
            ("color_height", 8 <= self.color_height <= 8192, "[8, 8192] px"),
            ("depth_fov_x_deg", 1 <= self.depth_fov_x_deg <= 170, "[1, 170] deg"),
            ("color_fov_x_deg", 1 <= self.color_fov_x_deg <= 170, "[1, 170] deg"),
            ("min_depth_m", 0.01 <= self.min_depth_m < self.max_depth_m,
             "[0.01 m, max_depth_m)"),
            ("max_depth_m", self.max_depth_m <= 20, "(min_depth_m, 20] m"),
            ("flying_pixel_probability", 0 <= self.flying_pixel_probability <= 1, "[0, 1]"),
            ("min_confidence", 0 <= self.min_confidence <= 1, "[0, 1]"),
            ("no_return_confidence", 0 <= self.no_return_confidence <= 1, "[0, 1]"),
        ]
        for name, ok, valid in checks:
            value = getattr(self, name)
            if not ok or (isinstance(value, float) and not math.isfinite(value)):
                raise ConfigError(f"{source}: `{name}` = {value} is out of range {valid}")
        for name in ("noise_floor_m", "noise_quadratic_m_per_m2", "edge_threshold_m",
                     "amplitude_at_1m", "color_noise_std"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{source}: `{name}` = {value} must be a finite number >= 0")
        for d in self.distractors:
            sizes = {"box": 3, "sphere": 1, "cylinder": 2}
            if d.kind not in sizes:
                raise ConfigError(f"{source}: distractor `{d.name}` kind `{d.kind}` is not one "
                                  f"of {sorted(sizes)}")
            if len(d.size) != sizes[d.kind] or not all(v > 0 for v in d.size):
                raise ConfigError(f"{source}: distractor `{d.name}` ({d.kind}) needs "
                                  f"{sizes[d.kind]} positive sizes [m], got {d.size}")
            if d.frame not in ("O", "W"):
                raise ConfigError(f"{source}: distractor `{d.name}` frame `{d.frame}` must be "
                                  f"\"O\" (opponent) or \"W\" (world)")
            if len(d.xyz_m) != 3 or len(d.rpy_deg) != 3 or len(d.rgba) != 4:
                raise ConfigError(f"{source}: distractor `{d.name}` needs 3 xyz_m, 3 rpy_deg "
                                  f"and 4 rgba values")


@dataclass
class ReplayCamera:
    """Play back frames recorded to disk (camera/recording.py has the folder format)."""
    # Folder holding the recording (meta.json + frame_NNNNNN.npz).
    folder: str = ""
    # Loop at the end of the recording (else the last frame is held).
    loop: bool = True
