"""Is the camera still delivering? The FrameGate: targets from fresh frames only.

The contract, for every camera backend: a camera that stops delivering
(unplugged, a USB reset, a stalled driver) keeps its last frame on
``camera_frame``, whose time stamp then ages. A frame older than
``max_age_s`` is stale: the gate passes no targets from it, so the strike
selector starts no strike and the arm holds in chudan (a strike already
running finishes: its plan needs no frames), and it says so in the log and on
its ``camera_status`` port. Fresh frames open the gate again.

``decide_within_s`` (at most ``max_age_s``) narrows what the selector may
act on: targets pass only from a frame at most that old, so a selector
looking more often than the camera delivers decides just after a frame
arrives, on the newest view, and never on one a frame period old.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from shunjun_drake.camera.frames import Intrinsics, empty_frame

log = logging.getLogger(__name__)


@dataclass
class FrameGateStatus:
    """The camera as the gate sees it (the FrameGate's ``camera_status`` output)."""
    time_s: float = 0.0               # when this status was computed (diagram time) [s]
    frame_time_s: float = math.nan    # the newest frame's time stamp [s]
    age_s: float = math.nan           # time_s - frame_time_s [s]
    fresh: bool = False               # age_s <= the gate's max_age_s
    stalls: int = 0                   # times the camera went stale so far
    stale_s: float = 0.0              # time spent stale so far (to the last check) [s]
    stale_since_s: float = math.nan   # when the current stall began, NaN when fresh [s]

    @property
    def message(self) -> str:
        if self.fresh:
            return f"delivering (newest frame {self.age_s * 1e3:.0f} ms old)"
        return (f"not delivering since t={self.stale_since_s:.2f} s (newest frame "
                f"{self.age_s:.2f} s old): holding in chudan")


class FrameGate(LeafSystem):
    """Passes targets on only while the camera's newest frame is fresh.

    .. pydrake_system::

        name: FrameGate
        input_ports:
        - camera_frame
        - targets
        output_ports:
        - targets
        - camera_status

    ``camera_frame``: the camera's CameraFrame (its ``time_s`` in diagram
    time). ``targets``: a list (e.g. CameraToArm's ArmTargets), passed
    unchanged when the newest frame is at most ``decide_within_s`` (default
    ``max_age_s``) old, else an empty list. ``camera_status``: a :class:`FrameGateStatus`. Every
    ``period_s`` the gate checks the age and logs when the camera stops and
    starts delivering (the stall count and time are kept in its state).
    """

    def __init__(self, *, max_age_s: float = 0.5, decide_within_s: float | None = None,
                 period_s: float = 0.05):
        super().__init__()
        decide_within_s = max_age_s if decide_within_s is None else decide_within_s
        if not 0 < decide_within_s <= max_age_s:
            raise ValueError(f"max_age_s = {max_age_s}, decide_within_s = {decide_within_s}: "
                             f"expected 0 < decide_within_s <= max_age_s [s]")
        self.max_age_s = float(max_age_s)
        self.decide_within_s = float(decide_within_s)
        one_pixel = Intrinsics(1, 1, 1.0, 1.0, 0.0, 0.0)
        self._frame = self.DeclareAbstractInputPort(
            "camera_frame", AbstractValue.Make(empty_frame(one_pixel, one_pixel, math.nan)))
        self._targets = self.DeclareAbstractInputPort("targets", AbstractValue.Make([]))
        # [stale (0/1), stale since [s], stalls, stale time to the last check [s], last check]
        self._state = self.DeclareDiscreteState(np.array([0.0, math.nan, 0.0, 0.0, 0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareAbstractOutputPort("targets", lambda: AbstractValue.Make([]),
                                       self._calc_targets)
        self.DeclareAbstractOutputPort("camera_status", lambda: AbstractValue.Make(FrameGateStatus()),
                                       self._calc_status)

    def _age(self, context) -> tuple[float, float]:
        frame_time = float(self._frame.Eval(context).time_s) if self._frame.HasValue(context) \
            else math.nan
        return frame_time, context.get_time() - frame_time

    def _fresh(self, age: float) -> bool:
        return age <= self.max_age_s       # NaN (no camera connected) is stale

    def _update(self, context, discrete_state):
        now = context.get_time()
        stale, since, stalls, stale_s, last = context.get_discrete_state(self._state).value()
        frame_time, age = self._age(context)
        fresh = self._fresh(age)
        if stale:
            stale_s += now - last
        if fresh and stale:
            log.warning("camera delivering again at t=%.2f s after %.2f s without frames",
                        now, now - since)
            stale, since = 0.0, math.nan
        elif not fresh and not stale:
            stale, since, stalls = 1.0, (frame_time + self.max_age_s if math.isfinite(frame_time)
                                         else now), stalls + 1
            stale_s += now - since
            log.warning("camera not delivering at t=%.2f s: newest frame %.2f s old (more than "
                        "%.2f s): no strike starts, holding in chudan", now, age, self.max_age_s)
        discrete_state.set_value(int(self._state), [stale, since, stalls, stale_s, now])
        return EventStatus.Succeeded()

    def _calc_targets(self, context, output):
        _, age = self._age(context)
        output.set_value(list(self._targets.Eval(context)) if age <= self.decide_within_s
                         else [])

    def _calc_status(self, context, output):
        stale, since, stalls, stale_s, _ = context.get_discrete_state(self._state).value()
        frame_time, age = self._age(context)
        output.set_value(FrameGateStatus(context.get_time(), frame_time, age, self._fresh(age),
                                      int(stalls), float(stale_s),
                                      float(since) if stale else math.nan))
