"""Scenario configuration of the camera backends (the CameraSource system is in camera/sources.py).

Pick one in a scenario file::

    camera: !NoCamera {}
    camera: !SimCamera {rate_hz: 30.0}
    camera: !ReplayCamera {folder: recordings/sim_3frames}
    camera: !RealSenseCamera {serial: "", width: 424, height: 240, fps: 30}
    camera: !RealSenseCamera {playback: recording.db3}
    camera: !MirrorCamera {rate_hz: 10.0}     # hardware in the loop (diagrams/hil.yaml)

Every backend exports the same ports (camera/sources.py documents them).
"""


from dataclasses import dataclass, field

from shunjun_drake.config import check, spec

#: The identity (serial) of the simulated camera, which calibrations record.
SIM_SERIAL = "sim"


@dataclass
class NoCamera:
    """No camera in the diagram (fast simulations, the real robot without perception)."""


#: Sizes of a distractor by kind: box (x, y, z), sphere (r,), cylinder (r, length) [m].
DISTRACTOR_SIZES = {"box": 3, "sphere": 1, "cylinder": 2}


@dataclass
class Distractor:
    """An extra, visual-only shape in the rendered scene (a look-alike that perception must reject).

    Registered straight in the SceneGraph (no body, no collision), so it can be
    added after the plant is finalized.
    """
    # Name of the geometry (unique in the scene).
    name: str = field(default="distractor", metadata=spec(nonempty=True))
    # box | sphere | cylinder.
    kind: str = field(default="box", metadata=spec(choices=tuple(DISTRACTOR_SIZES)))
    # box: (x, y, z) [m]; sphere: (r,) [m]; cylinder: (r, length along its z) [m].
    size: list[float] = field(default_factory=lambda: [0.06, 0.06, 0.06],
                              metadata=spec(0, 2, "m", lo_open=True, n=(1, 2, 3)))
    # Frame its pose is given in: "O" (the opponent's frame) or "W" (world).
    frame: str = field(default="O", metadata=spec(choices=("O", "W")))
    # Position [m] and roll-pitch-yaw [deg] in that frame (within the 5 m of a kendo court).
    xyz_m: list[float] = field(default_factory=lambda: [0.05, 0.16, 0.30],
                               metadata=spec(-5, 5, "m", n=3))
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0],
                                 metadata=spec(-360, 360, "deg", n=3))
    # Colour, red/green/blue/alpha in [0, 1].
    rgba: list[float] = field(default_factory=lambda: [0.85, 0.08, 0.08, 1.0],
                              metadata=spec(0, 1, n=4))

    def cross_checks(self):
        if len(self.size) != DISTRACTOR_SIZES[self.kind]:
            yield "size", (f"a {self.kind} needs {DISTRACTOR_SIZES[self.kind]} sizes [m] "
                           f"(box: x, y, z; sphere: r; cylinder: r, length)")


@dataclass
class SimCamera:
    """Render the scene with Drake's RgbdSensor: a DS325-like ToF camera with its noise.

    The depth image and the colour image registered to it share the depth
    intrinsics (320x240, 74 deg horizontal field of view, square pixels); the
    separate colour camera (640x480, 63.2 deg) shares the optical centre (the
    real DS325's 2.5 cm colour-depth baseline is not modelled).
    """
    # Frame rate [Hz].
    rate_hz: float = field(default=30.0, metadata=spec(0.1, 1000, "Hz"))
    # Depth image size [px].
    depth_width: int = field(default=320, metadata=spec(8, 4096, "px"))
    depth_height: int = field(default=240, metadata=spec(8, 4096, "px"))
    # Colour image size [px].
    color_width: int = field(default=640, metadata=spec(8, 8192, "px"))
    color_height: int = field(default=480, metadata=spec(8, 8192, "px"))
    # Horizontal field of view of the depth camera [deg] (DS325: about 74).
    depth_fov_x_deg: float = field(default=74.0, metadata=spec(1, 170, "deg"))
    # Horizontal field of view of the colour camera [deg] (DS325: about 63.2).
    color_fov_x_deg: float = field(default=63.2, metadata=spec(1, 170, "deg"))
    # Range in which the sensor returns depth [m] (DS325 close range: 0.15 to 1.0;
    # beyond max_depth_m there is no return); min below max, a cross check.
    min_depth_m: float = field(default=0.15, metadata=spec(0.01, 20, "m"))
    max_depth_m: float = field(default=1.5, metadata=spec(0.01, 20, "m"))
    # Depth noise standard deviation: floor + quadratic term * z^2 [m], for a
    # bright surface facing the camera; it grows as 1/sqrt(confidence). The
    # bounds are far beyond any ToF camera (10 cm floor).
    noise_floor_m: float = field(default=0.001, metadata=spec(0, 0.1, "m"))
    noise_quadratic_m_per_m2: float = field(default=0.003, metadata=spec(0, 0.1, "m/m^2"))
    # Depth discontinuity (second difference across a pixel) that makes it an edge pixel [m].
    edge_threshold_m: float = field(default=0.02, metadata=spec(0, 1, "m"))
    # Probability that an edge pixel is a flying pixel (a depth between the
    # foreground and the background).
    flying_pixel_probability: float = field(default=0.5, metadata=spec(0, 1))
    # Returned amplitude of a white surface facing the camera at 1 m, relative
    # to the amplitude that gives full confidence.
    amplitude_at_1m: float = field(default=1.2, metadata=spec(0, 100))
    # Confidence below which there is no return (depth NaN) [0, 1].
    no_return_confidence: float = field(default=0.03, metadata=spec(0, 1))
    # Confidence below which the point cloud marks a point invalid (NaN) [0, 1].
    min_confidence: float = field(default=0.15, metadata=spec(0, 1))
    # Colour noise standard deviation [0-255 units].
    color_noise_std: float = field(default=2.0, metadata=spec(0, 255))
    # Intensity of the renderer's headlight (1: Drake's default; the opponent
    # family's members scale it by their light_scale).
    light_intensity: float = field(default=1.0, metadata=spec(0.05, 10))
    # Extra visual-only shapes in the rendered scene (tests, benchmarks), names unique.
    distractors: list[Distractor] = field(default_factory=list)

    def cross_checks(self):
        if self.min_depth_m >= self.max_depth_m:
            yield "max_depth_m", f"expected above min_depth_m = {self.min_depth_m} m"
        names = [d.name for d in self.distractors]
        for i, name in enumerate(names):
            if name in names[:i]:
                yield f"distractors[{i}].name", "expected a name no other distractor has"

    def validate(self, source: str = "camera") -> "SimCamera":
        """Range checks beyond the YAML types; raises ConfigError naming the field."""
        return check(self, source, fix="Fix it in the scenario's `camera: !SimCamera` block.")


@dataclass
class MirrorCamera(SimCamera):
    """Hardware in the loop: the SimCamera's renderer and ToF model on the real station's mirror.

    On a station with ``!IcsServos`` the plant is a geometry-only mirror placed
    by the servos' replies; with this camera the mirror is the scenario's
    ``true_robot`` (the emulated arm's own geometry, which calibration has to
    find), and the camera renders it with the opponent where the scenario
    puts it, from the scenario's true camera pose with its scale error.
    """
    # Fault injection: stop delivering frames this long after the start [s] (the last
    # frame is held and ages, as an unplugged camera's would); 0 never stops.
    stop_after_s: float = field(default=0.0, metadata=spec(0, 1e6, "s"))


@dataclass
class ReplayCamera:
    """Play back frames recorded to disk (camera/recording.py has the folder format)."""
    # Folder holding the recording (meta.json + frame_NNNNNN.npz).
    folder: str = ""
    # Loop at the end of the recording (else the last frame is held).
    loop: bool = True


@dataclass
class RealSenseCamera:
    """An Intel RealSense RGB-D camera through pyrealsense2 (the `realsense` extra).

    The depth stream (z16) and the colour stream (rgb8) are opened at the sizes
    and rate asked for; the colour is registered to the depth grid
    (``rs.align``), and the intrinsics are the device's own, read from the
    stream profiles (camera/realsense.py). ``playback`` plays a recording
    (``.db3``, or a ``.bag`` of older SDKs) through the same pipeline instead,
    as fast as the diagram reads it (one frame per camera period of diagram
    time): the recording's own streams are used, and ``serial``, when set,
    must be the recorded camera's.

    The D4xx family streams depth at 424x240 (its smallest 16:9 mode) and
    colour at 424x240 too; 320x240 is a recording of the simulated camera.
    """
    # Serial number of the camera ("" = the first one found; `rs-enumerate-devices` lists them).
    serial: str = ""
    # Depth image size [px] and frame rate [Hz] (one of the camera's modes).
    width: int = field(default=424, metadata=spec(8, 4096, "px"))
    height: int = field(default=240, metadata=spec(8, 4096, "px"))
    fps: int = field(default=30, metadata=spec(1, 300, "Hz"))
    # Colour image size [px] (0 = the depth size).
    color_width: int = field(default=0, metadata=spec(0, 8192, "px"))
    color_height: int = field(default=0, metadata=spec(0, 8192, "px"))
    # A recording to play instead of a live camera ("" = live).
    playback: str = ""
    # Play the recording again from its start when it ends (else the camera is lost there).
    loop: bool = False
    # No new frame for this long makes the camera stale (the robot holds) [s] ...
    stale_after_s: float = field(default=0.2, metadata=spec(0.001, 60, "s"))
    # ... and for this long lost [s] (also at once when the recording ends or the SDK fails).
    lost_after_s: float = field(default=1.0, metadata=spec(0.001, 600, "s"))
    # Wait for the first frame when opening [s] (a RealSense needs about a second).
    start_timeout_s: float = field(default=5.0, metadata=spec(0.01, 60, "s"))

    def cross_checks(self):
        if self.stale_after_s > self.lost_after_s:
            yield "lost_after_s", f"expected at least stale_after_s = {self.stale_after_s} s"
        if (self.color_width == 0) != (self.color_height == 0):
            yield "color_height", "expected both colour sizes 0 (the depth size) or both set"

    def validate(self, source: str = "camera") -> "RealSenseCamera":
        """Range checks beyond the YAML types; raises ConfigError naming the field."""
        return check(self, source, fix="Fix it in the scenario's `camera: !RealSenseCamera` block.")
