"""The Intel RealSense backend of DeviceCamera, through pyrealsense2 (the `realsense` extra).

``RealSenseBackend(cfg)`` opens a live camera (the one with ``cfg.serial``,
or the first) or plays a recording (``cfg.playback``) through the same
``rs.pipeline``: depth z16 and colour, the colour registered to the depth
grid by ``rs.align(rs.stream.depth)``, depth scaled by the device's depth
units, the intrinsics read from the stream profiles. A recording plays with
real time off, so the playback waits for the diagram and no frame is lost to
a slow reader (and paused until the pipeline has started both streams, so the
first frame pair is not lost either); its end (without ``loop``) is reported
as :class:`CameraLost`.

The package imports without pyrealsense2; choosing the camera without it
raises MissingExtraError.
"""

import logging
from pathlib import Path

import numpy as np

from shunjun_drake.camera.config import RealSenseCamera
from shunjun_drake.camera.device import LIVE, CameraLost, DeviceFrame, DeviceInfo
from shunjun_drake.camera.frames import Intrinsics
from shunjun_drake.errors import CameraDeviceError, MissingExtraError

try:  # an optional extra: the package works without it
    import pyrealsense2 as rs
except ImportError:  # pragma: no cover - depends on the install
    rs = None

log = logging.getLogger(__name__)

INSTALL_HINT = "install it with `pip install shunjun_drake[realsense]` (pyrealsense2)"
#: How long a read waits for the next frame of a recording [ms] (it is ready at once
#: unless the file ended), and after the playback has reached the file's end (its last
#: frames may still be on their way through the pipeline).
_PLAYBACK_WAIT_MS = 2000
_PLAYBACK_END_WAIT_MS = 300


def require_pyrealsense2(what: str = "the RealSense camera"):
    """pyrealsense2, or MissingExtraError saying how to install it."""
    if rs is None:
        raise MissingExtraError(f"{what} needs pyrealsense2, which is not installed; "
                                f"{INSTALL_HINT}")
    return rs


def connected_serials() -> list[str]:
    """Serial numbers of the RealSense cameras connected now."""
    require_pyrealsense2()
    return [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]


def intrinsics_of(profile) -> Intrinsics:
    """Our Intrinsics from a video stream profile (both put pixel centres at integers)."""
    i = profile.as_video_stream_profile().get_intrinsics()
    if any(abs(c) > 1e-9 for c in i.coeffs) and profile.stream_type() == rs.stream.depth:
        log.warning("the depth stream has distortion %s %s; the cloud ignores it", i.model,
                    list(i.coeffs))
    return Intrinsics(int(i.width), int(i.height), float(i.fx), float(i.fy), float(i.ppx),
                      float(i.ppy))


_RGB = {"rgb8": (3, slice(None)), "bgr8": (3, slice(None, None, -1)),
        "rgba8": (4, slice(0, 3)), "bgra8": (4, slice(2, None, -1))}


def _rgb(frame) -> np.ndarray:
    name = str(frame.get_profile().format()).rpartition(".")[2]
    channels, pick = _RGB[name]
    a = np.asanyarray(frame.get_data()).reshape(frame.get_height(), frame.get_width(), channels)
    return np.ascontiguousarray(a[..., pick], dtype=np.uint8)


class RealSenseBackend:
    """A RealSense camera or recording, opened and streaming (DeviceBackend).

    Raises:
        MissingExtraError: pyrealsense2 is not installed.
        CameraDeviceError: no camera, none with that serial, the recording is
            missing or unreadable, or the streams cannot be opened as asked.
    """

    def __init__(self, cfg: RealSenseCamera):
        require_pyrealsense2()
        cfg.validate()
        self._playback_path = Path(cfg.playback) if cfg.playback else None
        self._pipe = rs.pipeline()
        rc = rs.config()
        if self._playback_path is not None:
            p = self._playback_path
            if not p.is_file():
                raise CameraDeviceError(
                    f"RealSense recording {p} does not exist; record one with `shunjun perceive "
                    f"record-realsense {p}` or fix `playback` in the scenario")
            rc.enable_device_from_file(str(p), repeat_playback=cfg.loop)
            rc.enable_stream(rs.stream.depth)
            rc.enable_stream(rs.stream.color)
            where = f"recording {p}"
            asked = "its recorded depth and colour streams"
        else:
            serials = connected_serials()
            if not serials:
                raise CameraDeviceError(
                    "no RealSense camera is connected (check the USB 3 cable and "
                    "`rs-enumerate-devices`), or set `playback` to a recording")
            if cfg.serial and cfg.serial not in serials:
                raise CameraDeviceError(f"no RealSense camera with serial {cfg.serial!r}; "
                                        f"connected: {serials}; fix `serial` in the scenario")
            if cfg.serial:
                rc.enable_device(cfg.serial)
            rc.enable_stream(rs.stream.depth, cfg.width, cfg.height, rs.format.z16, cfg.fps)
            rc.enable_stream(rs.stream.color, cfg.color_width or cfg.width,
                             cfg.color_height or cfg.height, rs.format.rgb8, cfg.fps)
            where = f"camera {cfg.serial or serials[0]}"
            asked = (f"depth {cfg.width}x{cfg.height} z16 and colour rgb8 at {cfg.fps} Hz "
                     f"(choose a mode the camera has: `rs-enumerate-devices`)")
        try:
            resolved = rc.resolve(rs.pipeline_wrapper(self._pipe))
        except RuntimeError as e:
            raise CameraDeviceError(f"cannot open the RealSense {where} with {asked}: {e}") from e
        device = resolved.get_device()
        self._playback = device.as_playback() if self._playback_path is not None else None
        if self._playback is not None:
            # Real time off: the playback waits for the reader. Paused until both
            # streams have started: else the pipeline's syncer can drop the first frame
            # pair (1 in 40 plays here; most plays when colour comes first).
            self._playback.set_real_time(False)
            self._playback.pause()
        serial = (device.get_info(rs.camera_info.serial_number)
                  if device.supports(rs.camera_info.serial_number) else "")
        if cfg.serial and serial != cfg.serial:
            raise CameraDeviceError(f"the RealSense {where} is serial {serial!r}, not the "
                                    f"{cfg.serial!r} the scenario asks for; fix `serial`")
        try:
            profile = self._pipe.start(rc)
        except RuntimeError as e:
            raise CameraDeviceError(f"cannot start the RealSense {where} with {asked}: {e}") from e
        try:
            if self._playback is not None:
                self._playback.resume()
            self._depth_scale = profile.get_device().first_depth_sensor().get_depth_scale()
            depth = profile.get_stream(rs.stream.depth)
            color = profile.get_stream(rs.stream.color)
            fmt = str(color.format()).rpartition(".")[2]
            if fmt not in _RGB:
                raise CameraDeviceError(f"the RealSense {where} gives colour as {fmt}; record "
                                        f"(or stream) colour as rgb8")
            name = (device.get_info(rs.camera_info.name)
                    if device.supports(rs.camera_info.name) else "RealSense")
            self.info = DeviceInfo(serial=serial, name=name, depth=intrinsics_of(depth),
                                   color=intrinsics_of(color), fps=float(depth.fps()),
                                   source=str(self._playback_path or LIVE))
            self._align = rs.align(rs.stream.depth)
            ok, first = self._pipe.try_wait_for_frames(int(1000 * cfg.start_timeout_s))
            if not ok:
                raise CameraDeviceError(f"the RealSense {where} sent no frame within "
                                        f"{cfg.start_timeout_s} s of starting")
            self._pending = first
        except BaseException:
            self._pipe.stop()
            raise
        self._open = True
        log.info("RealSense %s (%s, %s): depth %s, colour %s, %g Hz", serial, name,
                 self.info.source, self.info.depth, self.info.color, self.info.fps)

    def read(self) -> DeviceFrame | None:
        """The newest frame not yet read, or None; CameraLost when no more will come."""
        if not self._open:
            raise CameraLost("the camera was closed")
        frames, self._pending = self._pending, None
        if frames is None:
            frames = self._pipe.poll_for_frames()
        if not frames and self._playback is not None:
            ended = self._playback.current_status() == rs.playback_status.stopped
            ok, frames = self._pipe.try_wait_for_frames(
                _PLAYBACK_END_WAIT_MS if ended else _PLAYBACK_WAIT_MS)
            if not ok:
                if ended or self._playback.current_status() == rs.playback_status.stopped:
                    raise CameraLost(f"the recording {self._playback_path} ended")
                return None
        if not frames:
            return None
        return self._convert(frames)

    def _convert(self, frames) -> DeviceFrame | None:
        depth = frames.get_depth_frame()
        color = frames.get_color_frame()
        if not depth or not color:  # a partial set while the streams synchronise
            return None
        registered = self._align.process(frames).get_color_frame()
        z = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(self._depth_scale)
        z[z == 0] = np.nan
        return DeviceFrame(depth_m=z, color=_rgb(color), color_registered=_rgb(registered),
                           frame_number=int(depth.get_frame_number()),
                           device_time_s=1e-3 * float(depth.get_timestamp()))

    def close(self) -> None:
        if self._open:
            self._open = False
            self._pipe.stop()
