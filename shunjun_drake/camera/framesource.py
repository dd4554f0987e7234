"""FrameSource: the base of every camera system, a CameraFrame held in state and its ports.

camera/sources.py documents the ports; the simulated, replayed and device
cameras (sources.py, device.py) derive from it.
"""

import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageGrey8U, ImageRgba8U

from shunjun_drake.camera.frames import CameraFrame, Intrinsics, empty_frame

log = logging.getLogger(__name__)

#: The output ports of every frame source and of CameraSource.
CAMERA_PORTS = ("color_image", "depth_image", "confidence_image", "point_cloud_C", "camera_frame")


class FrameSource(LeafSystem):
    """Base: holds a CameraFrame in abstract state, updated at the camera rate.

    Subclasses implement ``_make_frame(context) -> CameraFrame``.
    """

    def __init__(self, *, depth: Intrinsics, color: Intrinsics, rate_hz: float):
        super().__init__()
        self._depth, self._color = depth, color
        self._frame_index = self.DeclareAbstractState(
            AbstractValue.Make(empty_frame(depth, color)))
        period = 1.0 / rate_hz
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        state = {self.abstract_state_ticket(self._frame_index)}
        self.DeclareAbstractOutputPort(
            "color_image", lambda: AbstractValue.Make(ImageRgba8U(color.width, color.height)),
            self._calc_color, prerequisites_of_calc=state)
        self.DeclareAbstractOutputPort(
            "depth_image", lambda: AbstractValue.Make(ImageDepth32F(depth.width, depth.height)),
            self._calc_depth, prerequisites_of_calc=state)
        self.DeclareAbstractOutputPort(
            "confidence_image",
            lambda: AbstractValue.Make(ImageGrey8U(depth.width, depth.height)),
            self._calc_confidence, prerequisites_of_calc=state)
        self.DeclareAbstractOutputPort(
            "point_cloud_C",
            lambda: AbstractValue.Make(np.zeros((depth.height, depth.width, 6), np.float32)),
            self._calc_cloud, prerequisites_of_calc=state)
        self.DeclareStateOutputPort("camera_frame", self._frame_index)

    @property
    def depth_intrinsics(self) -> Intrinsics:
        return self._depth

    @property
    def color_intrinsics(self) -> Intrinsics:
        return self._color

    def _frame(self, context) -> CameraFrame:
        return context.get_abstract_state(self._frame_index).get_value()

    def _update(self, context, state):
        try:
            frame = self._make_frame(context)
        except Exception as e:  # never let a bad frame stop the diagram
            log.error("camera frame at t=%.3f s failed, keeping the last one: %s",
                      context.get_time(), e)
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._frame_index).set_value(frame)
        return EventStatus.Succeeded()

    def _calc_color(self, context, output):
        f = self._frame(context)
        img = output.get_mutable_value()
        a = img.mutable_data
        a[..., :3] = f.color
        a[..., 3] = 255

    def _calc_depth(self, context, output):
        output.get_mutable_value().mutable_data[..., 0] = self._frame(context).depth_m

    def _calc_confidence(self, context, output):
        c = self._frame(context).confidence
        output.get_mutable_value().mutable_data[..., 0] = np.clip(
            np.rint(c * 255), 0, 255).astype(np.uint8)

    def _calc_cloud(self, context, output):
        output.set_value(self._frame(context).point_cloud_C)
