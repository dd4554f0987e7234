"""RealSenseRecorder: camera frames written as a RealSense recording by the vendor's SDK.

pyrealsense2's ``software_device`` stands in for the camera (a depth sensor
streaming z16 at 1 mm depth units, a colour sensor streaming rgb8 on the same
grid, identity extrinsics between them) and its ``recorder`` writes what it
streams to a
``.db3`` file (the SDK insists on that extension), which
``!RealSenseCamera {playback: FILE}`` plays through a normal pipeline. So
frames rendered by Drake's camera can be fed to the code that reads a real
camera. The colour stream is the frame's colour registered to the depth grid
(the simulated camera's: its 640x480 colour camera sees a narrower field than
the depth camera, so registering it would leave the depth image's edges
uncoloured), so the device camera's ``rs.align`` maps it pixel for pixel.
Depth is rounded to the depth unit (1 mm) and NaN (no return) becomes
0, as a RealSense reports it, and so does a pixel the frame's cloud marks
invalid (the simulated camera's low-confidence pixels: a RealSense drops its
own); colour is written as it is (lossless).

A camera with a per-axis scale error S (the simulated camera's) measures
exactly what a camera without one would whose focal lengths are
fx s_z / s_x and fy s_z / s_y: the recording is given those intrinsics, so
its back-projected cloud is the simulated one (within the depth unit).
"""

import os
from pathlib import Path

import numpy as np

from shunjun_drake.atomic import atomic_path
from shunjun_drake.camera.config import SIM_SERIAL
from shunjun_drake.camera.frames import CameraFrame, Intrinsics
from shunjun_drake.camera.realsense import require_pyrealsense2
from shunjun_drake.errors import ConfigError

#: Depth unit of the recordings [m] (a RealSense D4xx's default).
DEPTH_UNIT_M = 0.001
SUFFIX = ".db3"


def check_recording_path(path: str | os.PathLike) -> Path:
    """The path, or ConfigError when it does not end in .db3 (the SDK's recorder needs it)."""
    path = Path(path)
    if path.suffix != SUFFIX:
        raise ConfigError(f"{path}: a RealSense recording must end in {SUFFIX} "
                          f"(pyrealsense2's recorder insists on it)")
    return path


def scaled_intrinsics(intr: Intrinsics, scale) -> Intrinsics:
    """The intrinsics under which the back-projection of measured depth is the measured cloud."""
    sx, sy, sz = (float(s) for s in scale)
    return Intrinsics(intr.width, intr.height, intr.fx * sz / sx, intr.fy * sz / sy,
                      intr.cx, intr.cy)


def depth_to_z16(depth_m: np.ndarray, unit_m: float = DEPTH_UNIT_M) -> np.ndarray:
    """(H, W) depth [m], NaN = none -> uint16 counts of `unit_m`, 0 = none (as a RealSense)."""
    counts = np.rint(np.nan_to_num(depth_m, nan=0.0) / unit_m)
    counts[(counts < 0) | (counts > 65535)] = 0
    return counts.astype(np.uint16)


class RealSenseRecorder:
    """Write CameraFrames to a RealSense recording; use as a context manager (or close()).

    Args:
        path: the ``.db3`` file to write (replaced if it exists, once the recording is
            closed without an error: it is written beside it and renamed then).
        depth: the intrinsics of the depth grid (and of the registered colour).
        fps: frame rate written into the stream profiles [Hz].
        scale: the camera's per-axis scale error, folded into the intrinsics.
        serial, name: the identity the recording reports.

    Raises:
        MissingExtraError: pyrealsense2 is not installed.
        ConfigError: the path does not end in ``.db3``.
    """

    def __init__(self, path: str | os.PathLike, *, depth: Intrinsics, fps: int,
                 scale=(1.0, 1.0, 1.0), serial: str = SIM_SERIAL,
                 name: str = "shunjun_drake simulated camera"):
        rs = require_pyrealsense2("writing a RealSense recording")
        self.path = check_recording_path(path)
        self.depth = scaled_intrinsics(depth, scale)
        self._rs, self._fps = rs, int(fps)
        self._device = rs.software_device()
        self._device.register_info(rs.camera_info.serial_number, serial)
        self._device.register_info(rs.camera_info.name, name)
        self._depth_sensor = self._device.add_sensor("Depth")
        self._color_sensor = self._device.add_sensor("Color")
        self._depth_profile = self._depth_sensor.add_video_stream(
            self._stream(rs.stream.depth, 0, self.depth, rs.format.z16, 2), True)
        self._color_profile = self._color_sensor.add_video_stream(
            self._stream(rs.stream.color, 1, self.depth, rs.format.rgb8, 3), True)
        self._depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNIT_M)
        identity = rs.extrinsics()
        identity.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        identity.translation = [0.0, 0.0, 0.0]
        self._depth_profile.register_extrinsics_to(self._color_profile, identity)
        self._atomic = atomic_path(self.path)
        self._recorder = rs.recorder(str(self._atomic.__enter__()), self._device)
        for sensor, profile in ((self._depth_sensor, self._depth_profile),
                                (self._color_sensor, self._color_profile)):
            sensor.open(profile)
            sensor.start(lambda frame: None)
        self.count = 0
        self._number = 0

    def _stream(self, kind, uid: int, intr: Intrinsics, fmt, bpp: int):
        rs = self._rs
        i = rs.intrinsics()
        i.width, i.height = intr.width, intr.height
        i.fx, i.fy, i.ppx, i.ppy = intr.fx, intr.fy, intr.cx, intr.cy
        i.model, i.coeffs = rs.distortion.none, [0.0] * 5
        s = rs.video_stream()
        s.type, s.index, s.uid = kind, 0, uid
        s.width, s.height, s.fps, s.bpp, s.fmt, s.intrinsics = (
            intr.width, intr.height, self._fps, bpp, fmt, i)
        return s

    def _frame(self, pixels: np.ndarray, bpp: int, profile, time_ms: float, number: int):
        rs = self._rs
        f = rs.software_video_frame()
        f.pixels = np.ascontiguousarray(pixels)
        f.bpp, f.stride = bpp, pixels.shape[1] * bpp
        f.timestamp, f.domain = time_ms, rs.timestamp_domain.hardware_clock
        f.frame_number, f.profile = number, profile.as_video_stream_profile()
        return f

    def write(self, frame: CameraFrame, *, skip: int = 0) -> int:
        """Record one frame; `skip` frame numbers are left out before it (frames the
        camera dropped). Returns the frame's number (the first is 1)."""
        d = self.depth
        if frame.depth_m.shape != (d.height, d.width) or frame.color_registered.shape != (
                d.height, d.width, 3):
            raise ConfigError(f"frame of depth {frame.depth_m.shape} and registered colour "
                              f"{frame.color_registered.shape} does not fit the recording's "
                              f"{d.width}x{d.height} grid")
        self._number += 1 + int(skip)
        time_ms = 1e3 * float(frame.time_s)
        depth_m = np.where(np.isfinite(frame.point_cloud_C[..., 2]), frame.depth_m, np.nan)
        self._depth_sensor.on_video_frame(self._frame(depth_to_z16(depth_m), 2,
                                                      self._depth_profile, time_ms, self._number))
        self._color_sensor.on_video_frame(self._frame(np.asarray(frame.color_registered, np.uint8), 3,
                                                      self._color_profile, time_ms, self._number))
        self.count += 1
        return self._number

    def close(self, exc_info=(None, None, None)) -> None:
        """Stop the software sensors, finish the file and put it in place (or, after
        an error, remove it)."""
        if self._recorder is None:
            return
        for sensor in (self._depth_sensor, self._color_sensor):
            sensor.stop()
            sensor.close()
        self._recorder = None  # the SDK writes the file out when its recorder goes
        self._atomic.__exit__(*exc_info)

    def __enter__(self) -> "RealSenseRecorder":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close(exc_info)
