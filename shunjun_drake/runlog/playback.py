"""Sources that play a run log back into a diagram: its camera frames and its logged signals.

:class:`LoggedFrames` is a camera source with the ports of every other one
(camera/sources.py: ``color_image``, ``depth_image``, ``confidence_image``,
``point_cloud_C``, ``camera_frame``), sampled at the logged camera rate:
at an update at time t it shows the last logged frame stamped at or before
t. :class:`LoggedSignal` outputs a logged vector (the servo angles, the
planner's busy flag) as it was at each time.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from shunjun_drake.camera.frames import CameraFrame, Intrinsics
from shunjun_drake.camera.framesource import FrameSource
from shunjun_drake.errors import ConfigError

#: Times within this of each other are the same event [s] (periodic event times are exact
#: multiples; this only absorbs their last bit).
TIME_TOLERANCE_S = 1e-9


class LoggedFrames(FrameSource):
    """Camera frames from a run log.

    .. pydrake_system::

        name: LoggedFrames
        output_ports:
        - color_image
        - depth_image
        - confidence_image
        - point_cloud_C
        - camera_frame

    Args:
        frames: the log's CameraFrames (RunLogData.frames()), in time order.
        depth, color: their intrinsics; rate_hz: the camera rate of the run.
        scale: the per-axis scale error the run's camera reported.
    """

    def __init__(self, frames: list[CameraFrame], *, depth: Intrinsics, color: Intrinsics,
                 rate_hz: float, scale=(1.0, 1.0, 1.0)):
        if not frames:
            raise ConfigError("the run log holds no camera frames to play back")
        super().__init__(depth=depth, color=color, rate_hz=rate_hz)
        self._frames = frames
        self._times = np.array([f.time_s for f in frames])
        self.rate_hz = float(rate_hz)
        self.scale = np.asarray(scale, float)

    @property
    def end_time_s(self) -> float:
        return float(self._times[-1])

    def _make_frame(self, context) -> CameraFrame:
        i = int(np.searchsorted(self._times, context.get_time() + TIME_TOLERANCE_S,
                                side="right")) - 1
        return self._frames[max(i, 0)]


class LoggedSignal(LeafSystem):
    """A vector as logged: at time t the last sample at or before t (the first before it).

    .. pydrake_system::

        name: LoggedSignal
        output_ports:
        - y
    """

    def __init__(self, times_s, values, *, size: int):
        super().__init__()
        self._t = np.asarray(times_s, float)
        self._y = np.asarray(values, float).reshape(len(self._t), size) if len(self._t) else (
            np.zeros((1, size)))
        if not len(self._t):
            self._t = np.zeros(1)
        self.DeclareVectorOutputPort("y", size, self._calc,
                                     prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output: BasicVector):
        i = int(np.searchsorted(self._t, context.get_time() + TIME_TOLERANCE_S, side="right")) - 1
        output.SetFromVector(self._y[max(i, 0)])
