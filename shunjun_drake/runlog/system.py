"""RunLogger: the Drake system that writes a diagram's ports into a RunLog as it runs.

``add_run_logger(builder, runlog, ports, ...)`` connects the named output
ports it is given (any subset of :data:`LOGGER_INPUTS`) and returns the
system. It samples them with periodic events:

* every ``look_period_s`` from ``look_offset_s`` (the strike selector's period and
  offset): a new
  camera frame (by its time stamp) is logged; the planner's busy flag; while
  the arm is idle the detections in C and A with the servo angles they used; a
  new strike request as a decision (allowed techniques, seen targets, chosen,
  by which rule and why); a new or changed planner status as a plan.
* every ``servo_period_s``: servo commands and readings, and the servo status
  when its mode, errors, retries or failures change (and once a second).
* every ``command_period_s`` (on hardware: the servo interface's period, so
  that it sees each servo update and adds no step): a strike's first servo
  command, the first servo update after its plan's start (as app/bout_watch.py
  reads it), on /servo/first_command.

Besides run time, the decision carries the wall clock (``time.time()``) of
the first look that saw its frame and the first command the wall clock of the
event that saw it sent, so ``shunjun log summary`` can time frame to command
both ways (they differ by the real-time lag a busy loop dropped).

The look events are *unrestricted updates that change nothing*: Drake
evaluates every update of one time step on the state before it, so the
logger sees exactly the frame, detections and busy flag the selector saw in
its own update at that time -- which is what lets ``shunjun replay`` check a
decision against the log. The other events publish.
"""

from __future__ import annotations

import math
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem, PortDataType

from shunjun_drake.rules import MatchRules, allowed_techniques
from shunjun_drake.runlog import topics
from shunjun_drake.runlog.writer import RunLog, active_log

#: Inputs of the RunLogger: name -> (kind, size) with kind "abstract" or "vector".
LOGGER_INPUTS = {
    "camera_frame": ("abstract", 0),
    "targets_C": ("abstract", 0),
    "targets_A": ("abstract", 0),
    "busy": ("vector", 1),
    "request": ("abstract", 0),
    "history": ("abstract", 0),
    "choice": ("abstract", 0),
    "plan_figures": ("abstract", 0),
    "position_commanded": ("vector", 5),
    "position_measured": ("vector", 5),
    "status": ("abstract", 0),
}


class RunLogger(LeafSystem):
    """Writes the ports worth keeping into a RunLog (see the module docstring).

    .. pydrake_system::

        name: RunLogger
        input_ports:
        - camera_frame (optional)
        - targets_C (optional)
        - targets_A (optional)
        - busy (optional)
        - request (optional)
        - history (optional)
        - choice (optional)
        - plan_figures (optional)
        - position_commanded (optional)
        - position_measured (optional)
        - status (optional)

    Args:
        runlog: where to write.
        rules: the selector's MatchRules (to log which techniques were allowed).
        look_period_s: the selector's period [s].
        look_offset_s: the selector's first look [s].
        servo_period_s: how often servo traffic is logged [s] (0: never).
        frames: log camera frames (replay logs only the decisions, not the frames again).
        camera: the camera source (its ``depth_intrinsics`` and ``scale``), so a frame's
            cloud is logged as the depth that rebuilds it (topics.frame_messages).
        command_period_s: how often to look for a strike's first servo command [s]
            (0: never).
    """

    def __init__(self, runlog: RunLog, *, rules: MatchRules | None = None,
                 look_period_s: float = 0.1, look_offset_s: float = 0.0,
                 servo_period_s: float = 0.02, frames: bool = True,
                 camera=None, command_period_s: float = 0.0):
        super().__init__()
        self._log = runlog
        self._rules = rules or MatchRules()
        self._frames = frames
        self._look_period_s = look_period_s
        self._depth = getattr(camera, "depth_intrinsics", None)
        self._scale = getattr(camera, "scale", None)
        self._ports = {}
        for name, (kind, size) in LOGGER_INPUTS.items():
            self._ports[name] = (self.DeclareVectorInputPort(name, size) if kind == "vector"
                                 else self.DeclareAbstractInputPort(name, AbstractValue.Make(0)))
        self._last_frame_s = -math.inf
        self._last_request = 0
        self._last_plan = None
        self._last_status = None
        self._status_s = -math.inf
        self._seen: dict[float, set] = {}
        # the last looks' frames: look time -> (frame time stamp, wall when first seen)
        self._look_frames: dict[float, tuple[float | None, float | None]] = {}
        self._frame_wall = (math.nan, math.nan)  # (newest frame's time stamp, wall seen)
        self._commanded = 0  # request id of the last strike whose first command was logged
        self.DeclarePeriodicUnrestrictedUpdateEvent(look_period_s, look_offset_s, self._look)
        if servo_period_s > 0:
            self.DeclarePeriodicPublishEvent(servo_period_s, 0.0, self._servos)
        if command_period_s > 0:
            self.DeclarePeriodicPublishEvent(command_period_s, 0.0, self._first_command)

    def _value(self, context, name):
        port = self._ports[name]
        return port.Eval(context) if port.HasValue(context) else None

    def _look(self, context, state):
        t = context.get_time()
        frame = self._value(context, "camera_frame")
        self._look_frames = {k: v for k, v in self._look_frames.items() if k >= t - 3 *
                             self._look_period_s}
        if frame is not None and frame.time_s != self._frame_wall[0]:
            self._frame_wall = (float(frame.time_s), time.time())
        self._look_frames[t] = self._frame_wall if frame is not None else (None, None)
        if self._frames and frame is not None and frame.time_s > self._last_frame_s:
            self._last_frame_s = frame.time_s
            for topic, msg in topics.frame_messages(
                    frame, depth=self._depth, scale=self._scale,
                    stamp_s=frame.time_s + self._log.offset_s):
                self._log.write(topic, frame.time_s, msg)
        busy_v = self._value(context, "busy")
        busy = bool(busy_v is not None and busy_v[0] > 0.5)
        if busy_v is not None:      # every look: replay also learns which looks were made
            self._log.write("/strategy/busy", t, {"busy": busy})
        if not busy:
            targets_C = self._value(context, "targets_C")
            targets_A = self._value(context, "targets_A")
            if targets_C is not None or targets_A is not None:
                q = self._value(context, "position_measured")
                targets_A = targets_A or []
                self._log.write("/perception/detections", t, topics.detections(
                    targets_C or [], targets_A, source="diagram",
                    frame_time_s=frame.time_s if frame is not None else None, q=q, busy=busy))
                self._log.write("/perception/scene", t,
                                topics.scene_update(t + self._log.offset_s, targets_A))
                self._seen = {t: {a.kind for a in targets_A}}
        self._decision(context)
        status = self._value(context, "plan_figures")
        if status is not None and status.request_id > 0:
            key = (status.request_id, status.ok, status.message)
            if key != self._last_plan:
                self._last_plan = key
                self._log.write("/planning/plan", t, topics.plan(status))
        return EventStatus.DidNothing()

    def _decision(self, context):
        request = self._value(context, "request")
        if request is None or request.request_id <= self._last_request:
            return
        self._last_request = request.request_id
        history = self._value(context, "history") or []
        chosen_s = history[-1].time_s if history else context.get_time()
        before = history[:-1]
        seen = self._seen.get(chosen_s, set())
        # the selector chose at an earlier look, from the frame that look saw
        frame_s, frame_wall = self._look_frames.get(chosen_s, (None, None))
        choice = self._value(context, "choice")     # the selector's StrikeChoice, if wired
        how = ({"rule": choice.rule, "probabilities": choice.probabilities}
               if choice is not None and choice.rule else {})
        decision = topics.decision(
            request, before, seen, allowed_techniques(before, chosen_s, self._rules),
            time_s=chosen_s, frame_time_s=frame_s, **how)
        self._log.write("/strategy/decision", chosen_s, {
            **decision, "frame_wall_unix_s": frame_wall})

    def _first_command(self, context):
        plan = self._value(context, "plan_figures")
        status = self._value(context, "status")
        if (plan is None or status is None or not plan.ok
                or plan.request_id <= self._commanded
                or not status.time_s > plan.start_time_s + 1e-9):
            return EventStatus.DidNothing()
        self._commanded = plan.request_id
        cmd = self._value(context, "position_commanded")
        self._log.write("/servo/first_command", status.time_s, {
            "request_id": int(plan.request_id),
            "technique": plan.plan.request.technique if plan.plan is not None else None,
            "time_s": float(status.time_s), "plan_start_s": float(plan.start_time_s),
            "wall_unix_s": time.time(),
            "commanded_rad": None if cmd is None else np.asarray(cmd)})
        return EventStatus.Succeeded()

    def _servos(self, context):
        t = context.get_time()
        cmd = self._value(context, "position_commanded")
        meas = self._value(context, "position_measured")
        if cmd is not None or meas is not None:
            self._log.write("/servo/state", t, {
                "commanded_rad": None if cmd is None else np.asarray(cmd),
                "measured_rad": None if meas is None else np.asarray(meas)})
        status = self._value(context, "status")
        if status is not None:
            key = (status.mode, status.rejected_commands, status.last_error,
                   tuple((h.retries, h.failures) for h in status.health))
            if key != self._last_status or t - self._status_s >= 1.0:
                self._last_status, self._status_s = key, t
                self._log.write("/servo/status", t, topics.servo_status(status))
        return EventStatus.DidNothing()


class PortLogger(LeafSystem):
    """Writes one port to one topic: every `period_s`, or only when its value changed.

    .. pydrake_system::

        name: PortLogger
        input_ports:
        - u

    The value goes through `encode` (default: as it is, for a protobuf message or
    anything :func:`shunjun_drake.runlog.topics.to_plain` takes) and is written at the
    event's time. Made by :func:`log_port`.
    """

    def __init__(self, runlog: RunLog, topic: str, model, *, period_s: float = 0.1,
                 encode=None, on_change: bool = True):
        super().__init__()
        self._log, self._topic, self._on_change = runlog, topic, on_change
        self._encode = encode or (lambda v: v)
        self._last = None
        if isinstance(model, int):
            self._u = self.DeclareVectorInputPort("u", model)
        else:
            self._u = self.DeclareAbstractInputPort("u", model)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)

    def _publish(self, context):
        if not self._u.HasValue(context):
            return EventStatus.DidNothing()
        value = self._u.Eval(context)
        msg = self._encode(np.array(value) if isinstance(value, np.ndarray) else value)
        plain = msg if hasattr(msg, "SerializeToString") else topics.to_plain(msg)
        if self._on_change and plain == self._last:
            return EventStatus.DidNothing()
        self._last = plain
        self._log.write(self._topic, context.get_time(), msg)
        return EventStatus.Succeeded()


def log_port(builder, port, topic: str, *, period_s: float = 0.1, encode=None,
             on_change: bool = True, name: str | None = None) -> PortLogger | None:
    """One call to log any output port of a diagram being built on `topic` (in the active
    log; nothing, and None, when no log is open). See :class:`PortLogger`."""
    runlog = active_log()
    if runlog is None:
        return None
    model = port.size() if port.get_data_type() == PortDataType.kVectorValued else (
        port.Allocate())
    logger = builder.AddNamedSystem(name or "log" + topic.replace("/", "_"), PortLogger(
        runlog, topic, model, period_s=period_s, encode=encode, on_change=on_change))
    builder.Connect(port, logger.get_input_port())
    return logger


def add_run_logger(builder, runlog: RunLog, ports: dict, *, name: str = "run_logger",
                   **kw) -> RunLogger:
    """Add a RunLogger and connect ``ports`` (input name -> an OutputPort) to it."""
    logger = builder.AddNamedSystem(name, RunLogger(runlog, **kw))
    for input_name, port in ports.items():
        builder.Connect(port, logger.GetInputPort(input_name))
    return logger
