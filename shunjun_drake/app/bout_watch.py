"""A bout on the real station: its Simulator monitor (BoutWatch) and its real-time pacing.

It ends the bout when the servo interface latches a safe stop (the emulator
killed, the adapter unplugged: the servos hold or go limp, and the bout is
over), and it times each strike from the camera frame it was chosen on to the
first servo command of the strike planned from it, in diagram time and in wall
time.

How the times are read. The monitor runs after every simulator step; a step
ends at the next event time, and the state it sees holds the updates of the
step's start. So the frame the selector chose from is the frame the monitor
saw one call before the request appeared (the selector reads the camera's
state from before the simultaneous camera update); the frame's wall time is
when the monitor first saw it, just after it was rendered and noised (what a
device's driver would stamp on delivery); a strike's first command is the
first servo update after the planner's update that planned it (the servo
interface reads the planner's state from before the simultaneous plan), and
its wall time is when the monitor first saw that update done, just after its
bytes went out.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from pydrake.systems.framework import EventStatus


@dataclass
class StrikeTiming:
    """One strike's way from its camera frame to its first servo command."""
    request_id: int
    technique: str
    frame_time_s: float          # the frame's time stamp (diagram time) [s]
    chosen_s: float = math.nan   # the selector's choice [s]
    planned_s: float = math.nan  # the planner's update that planned it (plan start) [s]
    first_command_s: float = math.nan   # the servo update that sent its first command [s]
    frame_wall_s: float = math.nan      # time.perf_counter() when the frame was delivered
    first_command_wall_s: float = math.nan

    @property
    def frame_to_command_ms(self) -> float:
        """Wall time from the frame's delivery to the strike's first servo command [ms]."""
        return (self.first_command_wall_s - self.frame_wall_s) * 1e3

    @property
    def frame_to_command_sim_ms(self) -> float:
        """The same in diagram time [ms]."""
        return (self.first_command_s - self.frame_time_s) * 1e3


class BoutWatch:
    """A Simulator monitor (see the module docstring); call with the root context."""

    def __init__(self, bout, root_context):
        station = bout.station
        self._station_context = station.GetMyContextFromRoot(root_context)
        self._servo_status = station.GetOutputPort("status")
        self._frame = station.GetOutputPort("camera_frame")
        self._request = bout.selector.GetOutputPort("request")
        self._selector_context = bout.selector.GetMyContextFromRoot(root_context)
        self._plan = bout.planner.GetOutputPort("plan_figures")
        self._planner_context = bout.planner.GetMyContextFromRoot(root_context)
        self._frame_seen = (math.nan, math.nan)   # (time stamp, wall) of the newest frame
        self._request_id = 0
        self._timings: dict[int, StrikeTiming] = {}
        #: The ServoStatus that latched a safe stop (None while the servos run).
        self.safe_stop = None

    @property
    def stopped(self) -> bool:
        return self.safe_stop is not None

    def timings(self) -> list[StrikeTiming]:
        return [self._timings[k] for k in sorted(self._timings)]

    def __call__(self, root_context) -> EventStatus:
        now = time.perf_counter()
        t = root_context.get_time()
        used_frame = self._frame_seen
        frame_time = float(self._frame.Eval(self._station_context).time_s)
        if frame_time != self._frame_seen[0]:
            self._frame_seen = (frame_time, now)
        request = self._request.Eval(self._selector_context)
        if request.request_id > self._request_id:
            self._request_id = request.request_id
            self._timings[request.request_id] = StrikeTiming(
                request.request_id, request.technique, used_frame[0], chosen_s=t,
                frame_wall_s=used_frame[1])
        plan = self._plan.Eval(self._planner_context)
        timing = self._timings.get(plan.request_id)
        status = self._servo_status.Eval(self._station_context)
        if timing is not None and plan.ok and math.isnan(timing.first_command_s):
            timing.planned_s = plan.start_time_s
            if status.time_s > plan.start_time_s + 1e-9:
                timing.first_command_s, timing.first_command_wall_s = status.time_s, now
        if status.safe_stop:
            self.safe_stop = status
            return EventStatus.ReachedTermination(None, status.last_error)
        return EventStatus.DidNothing()


class RealTimeLag:
    """How the bout keeps real time on hardware when the loop cannot.

    Drake paces a simulator against the wall clock since its last
    ResetStatistics, and when behind runs flat out until it has caught up: after a
    long plan or a busy CPU that would send the servos a burst of commands, the
    strike faster than planned. Up to `catch_up_s` of lag is made up; beyond, the
    pacing restarts from now and the lag is dropped (the bout runs late, never
    fast); `dropped_s` sums it.
    """

    def __init__(self, catch_up_s: float = 0.05):
        self.catch_up_s = catch_up_s
        self.dropped_s = 0.0
        self._t0 = self._wall0 = None

    def check(self, simulator) -> None:
        t, wall = simulator.get_context().get_time(), time.perf_counter()
        if self._t0 is not None:
            behind = (wall - self._wall0) - (t - self._t0)
            if behind <= self.catch_up_s:
                return
            self.dropped_s += behind
        simulator.ResetStatistics()
        self._t0, self._wall0 = t, wall
