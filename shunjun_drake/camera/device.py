"""DeviceCamera: a real RGB-D camera in the diagram, behind a small backend protocol.

A backend (camera/realsense.py is the first) opens the device, reports what
it is (:class:`DeviceInfo`: serial, the device's own intrinsics, frame rate)
and hands over frames (:class:`DeviceFrame`: depth in metres on the depth
grid, the colour image and the colour registered to the depth grid, the
device's frame number and time stamp). :class:`DeviceCamera` turns them into
the CameraFrame every camera source exports (camera/sources.py), so the
detector cannot tell a device from the simulation, and watches the stream:

* ``camera_status`` -- AbstractValue of :class:`CameraStatus`: ``ok``,
  ``stale`` (no new frame for ``stale_after_s``) or ``lost`` (none for
  ``lost_after_s``, or the backend said the device or recording is gone:
  latched), the frames delivered, the frames dropped (gaps in the device's
  frame numbers: frames lost on the cable, in the SDK, or produced while the
  diagram was not looking), the age of the newest frame and why it was lost.

A frame's ``time_s`` is the diagram time at which it was read (as a replayed
frame's is); ``CameraStatus.device_time_s`` keeps the device's own stamp.
Ages are diagram time: on hardware the station runs in real time, in tests a
recording plays as fast as the diagram reads it.

The robot must not act on an old picture: whoever drives the arm from the
camera holds (commands the measured posture and plans nothing) while
``camera_status.ok`` is false, and says so (``CameraStatus.describe()``).

Adding a backend (another SDK) is one module (camera/realsense.py is the
example) with a class opened from its config that has ``info: DeviceInfo``,
``read() -> DeviceFrame | None`` (None: nothing new yet; raise
:class:`CameraLost` when the device or the recording is gone) and
``close()``; its config dataclass (camera/config.py, with ``stale_after_s``
and ``lost_after_s``) is named in ``Scenario.camera`` and in
``DEVICE_BACKENDS`` (camera/sources.py).
"""

import logging
import math
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus

from shunjun_drake.camera.frames import CameraFrame, Intrinsics
from shunjun_drake.camera.framesource import FrameSource

log = logging.getLogger(__name__)

#: DeviceInfo.source of a live device.
LIVE = "live"
#: CameraStatus.state values, from good to bad.
CAMERA_STATES = ("ok", "stale", "lost")


class CameraLost(Exception):
    """Raised by a backend's read(): the device or recording will deliver no more frames."""


@dataclass(frozen=True)
class DeviceInfo:
    """What a backend opened: its identity, intrinsics and frame rate."""
    serial: str
    name: str
    depth: Intrinsics
    color: Intrinsics
    fps: float
    # Where the frames come from: LIVE, or the recording's path.
    source: str = LIVE


@dataclass
class DeviceFrame:
    """One frame as a backend delivers it (shapes as CameraFrame's)."""
    depth_m: np.ndarray           # (H, W) float32 [m], NaN = no return
    color: np.ndarray             # (Hc, Wc, 3) uint8
    color_registered: np.ndarray  # (H, W, 3) uint8, on the depth grid
    frame_number: int             # the device's frame counter
    device_time_s: float          # the device's time stamp [s]


class DeviceBackend(Protocol):
    info: DeviceInfo

    def read(self) -> DeviceFrame | None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class CameraStatus:
    """The camera's health, as the ``camera_status`` port reports it."""
    state: str = "lost"          # ok | stale | lost
    frames: int = 0              # frames delivered to the diagram
    drops: int = 0               # frames the device numbered that the diagram never got
    age_s: float = math.inf      # diagram time since the newest frame was read [s]
    frame_number: int = -1       # the device's number of the newest frame (-1: none yet)
    device_time_s: float = math.nan  # the device's time stamp of the newest frame [s]
    serial: str = ""
    error: str = ""              # why the camera is lost ("" otherwise)

    @property
    def ok(self) -> bool:
        return self.state == "ok"

    def describe(self) -> str:
        text = (f"camera {self.serial or '?'} {self.state}: {self.frames} frames, "
                f"{self.drops} dropped, newest {self.age_s:.3f} s old")
        return text + (f" ({self.error})" if self.error else "")


@dataclass(frozen=True)
class _Track:
    """What the system remembers between updates (abstract state)."""
    frames: int = 0
    drops: int = 0
    frame_number: int = -1
    device_time_s: float = math.nan
    t_read_s: float = math.nan   # diagram time of the newest frame
    t_start_s: float = math.nan  # diagram time of the first update
    t_update_s: float = math.nan  # diagram time of the last update
    error: str = ""              # latched: the backend said it is gone


class DeviceCamera(FrameSource):
    """A real camera's frames, read at the camera rate, and its health.

    .. pydrake_system::

        name: DeviceCamera
        output_ports:
        - color_image
        - depth_image
        - confidence_image
        - point_cloud_C
        - camera_frame
        - camera_status

    A device gives no confidence: it is 1 where there is depth and 0 where
    there is none. The cloud is the depth back-projected with the device's
    depth intrinsics (no scale error is known for a device; the calibration's
    S takes it up) and coloured with the registered colour.

    A live device is asked for its newest frame at twice its frame rate (so
    that a frame is not missed between two updates); a recording gives one
    frame per period of its frame rate.

    Args:
        backend: an opened backend (DeviceBackend); the system closes it in close().
        stale_after_s, lost_after_s: the status thresholds [s].
    """

    def __init__(self, backend: DeviceBackend, *, stale_after_s: float, lost_after_s: float):
        info = backend.info
        super().__init__(depth=info.depth, color=info.color,
                         rate_hz=info.fps * (2.0 if info.source == LIVE else 1.0))
        self._backend, self.info = backend, info
        self.rate_hz = float(info.fps)
        self.serial = info.serial
        #: A device's scale error is unknown (the calibration's S takes it up).
        self.scale = np.ones(3)
        self._stale, self._lost = float(stale_after_s), float(lost_after_s)
        self._rays = info.depth.rays()
        self._track_index = self.DeclareAbstractState(AbstractValue.Make(_Track()))
        self.DeclareAbstractOutputPort(
            "camera_status", lambda: AbstractValue.Make(CameraStatus()), self._calc_status,
            prerequisites_of_calc={self.abstract_state_ticket(self._track_index),
                                   self.time_ticket()})

    def _update(self, context, state):
        t = context.get_time()
        track = context.get_abstract_state(self._track_index).get_value()
        if t == track.t_update_s:  # the initialization and the periodic update at t = 0
            return EventStatus.DidNothing()
        if math.isnan(track.t_start_s):
            track = replace(track, t_start_s=t)
        track = replace(track, t_update_s=t)
        new = None
        if not track.error:
            try:
                new = self._backend.read()
            except CameraLost as e:
                log.error("camera %s lost at t=%.3f s: %s", self.serial, t, e)
                track = replace(track, error=str(e))
            except Exception as e:  # an SDK failure must not stop the diagram
                log.error("camera %s failed at t=%.3f s: %s", self.serial, t, e)
                track = replace(track, error=f"{type(e).__name__}: {e}")
        if new is not None:
            gap = new.frame_number - track.frame_number - 1
            # A recording played again from its start numbers its frames anew: no drop.
            drops = track.drops + (gap if track.frame_number >= 0 and gap > 0 else 0)
            track = replace(track, frames=track.frames + 1, drops=drops,
                            frame_number=new.frame_number, device_time_s=new.device_time_s,
                            t_read_s=t)
            state.get_mutable_abstract_state(self._frame_index).set_value(
                self._camera_frame(new, t))
        state.get_mutable_abstract_state(self._track_index).set_value(track)
        return EventStatus.Succeeded()

    def _camera_frame(self, f: DeviceFrame, t: float) -> CameraFrame:
        """The frame with its cloud: organized_cloud's (camera/frames.py), written in place
        with the rays computed once (a third of the time, at 320x240)."""
        z = np.asarray(f.depth_m, np.float32)
        cloud = np.empty(z.shape + (6,), np.float32)
        np.multiply(self._rays[..., 0], z, out=cloud[..., 0])  # NaN depth: NaN point
        np.multiply(self._rays[..., 1], z, out=cloud[..., 1])
        cloud[..., 2] = z
        cloud[..., 3:] = f.color_registered
        return CameraFrame(t, f.color, f.color_registered, z,
                           np.isfinite(z).astype(np.float32), cloud)

    def _calc_status(self, context, output):
        track = context.get_abstract_state(self._track_index).get_value()
        output.set_value(status_of(track, context.get_time(), self._stale, self._lost,
                                   self.serial))

    def close(self) -> None:
        """Stop the device (or the playback)."""
        self._backend.close()


def status_of(track: _Track, t: float, stale_after_s: float, lost_after_s: float,
              serial: str) -> CameraStatus:
    """The status at diagram time t: lost when latched or too old, stale when old."""
    since = track.t_read_s if track.frames else track.t_start_s
    age = t - since if not math.isnan(since) else math.inf
    error = track.error
    if error or age > lost_after_s:
        state = "lost"
        error = error or f"no frame for {age:.3f} s (lost after {lost_after_s} s)"
    elif age > stale_after_s or not track.frames:
        state = "stale"
    else:
        state = "ok"
    return CameraStatus(state=state, frames=track.frames, drops=track.drops,
                        age_s=(t - track.t_read_s) if track.frames else math.inf,
                        frame_number=track.frame_number, device_time_s=track.device_time_s,
                        serial=serial, error=error)
