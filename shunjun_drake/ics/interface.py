"""IcsServoInterface: the hardware ServoInterface, driving KONDO servos over an IcsBus."""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from shunjun_drake.errors import (
    JointLimitError,
    ServoPortError,
    ServoProtocolError,
    ServoTimeoutError,
)
from shunjun_drake.ics.bus import IcsBus
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.robot import JOINT_NAMES, NUM_JOINTS, RobotParams
from shunjun_drake.servo_status import ServoHealth, ServoStatus

logger = logging.getLogger(__name__)

_BUS_ERRORS = (ServoTimeoutError, ServoProtocolError, ServoPortError)
_perf = time.perf_counter


@dataclass
class _Window:
    """The fault policy's memory of the recent updates (a ring of miss_window_updates)."""
    misses: np.ndarray              # (W, 5) bool: servo j failed in that update
    durations_s: np.ndarray         # (W,) wall-clock time each update took [s]
    n: int = 0                      # updates recorded
    warned_at_s: float = -math.inf  # perf_counter of the last rate warning

    def record(self, miss: np.ndarray, duration_s: float) -> None:
        k = self.n % len(self.durations_s)
        self.misses[k] = miss
        self.durations_s[k] = duration_s
        self.n += 1

    def recent(self) -> tuple[np.ndarray, np.ndarray]:
        m = min(self.n, len(self.durations_s))
        if self.n <= len(self.durations_s):
            return self.misses[:m], self.durations_s[:m]
        return self.misses, self.durations_s


class IcsServoInterface(LeafSystem):
    """Sends servo angles to the five ICS servos and publishes what they report.

    .. pydrake_system::

        name: IcsServoInterface
        input_ports:
        - position
        - free
        - halt
        output_ports:
        - position_commanded
        - position_measured
        - state_estimated
        - status

    ``position`` (5): desired servo angles [rad]. ``free`` (1, optional): while
    above 0.5 every servo gets the ICS free command (torque off, limp: the
    referee's 待て on request) and the mode is "free"; when it drops, each servo is
    captured again where it was left and ramps to ``position`` (the soft start).
    A rise of ``free`` does not wait for the next periodic update: a per-step
    publish sends the free commands at the end of the very step whose event raised
    it (the referee's tick), before any later event of the diagram runs -- a camera
    frame rendered in between would otherwise hold the torque on for its whole
    render (tens of ms). The update then keeps them free as before.
    ``halt`` (1, optional): above 0.5 while ``position`` is the referee's 待て
    brake command (one checked posture, held: match/brake.py). Its rise likewise
    does not wait for the next periodic update: the same per-step publish sends
    ``position`` to every servo at the end of the referee's step, so the servos
    brake and the bus's command stops changing before a later event (a camera
    frame) runs. Only a command the update would send unchanged goes early
    (running, soft start done, within the limits); the update then sends it again.
    ``position_commanded`` (5):
    the last command actually sent [rad]. ``position_measured`` (5): the
    servos' replies [rad]. ``state_estimated`` (10): measured q, then v from a
    low-pass-filtered finite difference [rad/s]. ``status``:
    :class:`ServoStatus` (backend "ics") with per-servo health counters, the
    time of each joint's reading (``measured_time_s``: a reading older than the
    status's ``time_s`` is stale, its servo did not answer the newest update)
    and the loop's update time.

    Every output is computed from state, so nothing feeds through from
    ``position``. A periodic unrestricted update (``config.period_s``) sends
    the five positions and stores the replies.

    Safety: a NaN or out-of-limit input is never sent: the last good command
    is held, ``status.rejected_commands`` counts it and ``status.last_error``
    names the joint, value and limits. A failed transaction (after the bus's
    retries) holds every joint at its last good command ("holding"). The
    interface latches a safe stop (``config.safe_stop``: "hold" keeps
    commanding the last good positions, "free" turns the torque off at once)
    when the port fails (then no command can be sent: the servos keep their
    last one), after ``config.max_consecutive_failures`` failed updates of one
    servo, or when more than ``config.max_miss_fraction`` of the last
    ``config.miss_window_updates`` updates of one servo failed. The latch
    records its simulation time and the wall-clock time since the newest good
    reply. No bus or input error escapes the update.

    When the updates take longer than the period allows (retries and
    timeouts on a bad bus) the loop cannot keep its rate: a warning names the
    rate it can reach (at most every 5 s while it lasts).

    Soft start: at initialization each servo is captured (free, read, hold at
    the read position); the command then ramps from there to the input over
    ``config.soft_start_ramp_s``. A servo that does not answer at start is
    captured at a later update and is not commanded until then.

    Args:
        config: the scenario's IcsServos block.
        robot: joint limits (servo angles) the commands are checked against.
        bus: an open IcsBus; when None one is opened from config at
            initialization (and closed by :meth:`close`).
    """

    #: Seconds between two warnings that the loop cannot keep its rate.
    RATE_WARNING_INTERVAL_S = 5.0

    def __init__(self, config: IcsServos, robot: RobotParams, bus: IcsBus | None = None):
        super().__init__()
        self._config = copy.deepcopy(config).validate()
        self._robot = copy.deepcopy(robot).validate()
        self._maps = self._config.joint_maps()
        self._ids = list(self._config.ids)
        self._limits_ics = [m.ics_range(lo, hi) for m, lo, hi in
                            zip(self._maps, self._robot.lower, self._robot.upper)]
        self._bus = bus
        self._own_bus = bus is None
        self._dt = float(self._config.period_s)
        tau = self._config.velocity_filter_s
        self._alpha = self._dt / (tau + self._dt)

        n = NUM_JOINTS
        w = self._config.miss_window_updates
        q0 = np.clip(np.asarray(self._config.neutral_angle_rad), self._robot.lower,
                     self._robot.upper)
        self._cmd = self.DeclareDiscreteState(q0)                  # last good command sent
        self._q = self.DeclareDiscreteState(q0)                    # measured
        self._x = self.DeclareDiscreteState(np.concatenate([q0, np.zeros(n)]))
        # per joint: ramp start time, ramp start angle, captured (0/1)
        self._ramp = self.DeclareDiscreteState(np.concatenate([np.zeros(n), q0, np.zeros(n)]))
        self._status = self.DeclareAbstractState(AbstractValue.Make(ServoStatus(
            backend="ics", mode="starting", measured_time_s=[-math.inf] * n)))
        self._window = self.DeclareAbstractState(AbstractValue.Make(
            _Window(np.zeros((w, n), dtype=bool), np.zeros(w))))
        self.DeclareVectorInputPort("position", n)
        self._free_in = self.DeclareVectorInputPort("free", 1)
        self._halt_in = self.DeclareVectorInputPort("halt", 1)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._update)
        # The free request and the 待て's brake command go on the bus at the end of the
        # step that raised them, not at the next periodic update (see _at_once).
        self.DeclarePerStepPublishEvent(self._at_once)
        self.DeclareStateOutputPort("position_commanded", self._cmd)
        self.DeclareStateOutputPort("position_measured", self._q)
        self.DeclareStateOutputPort("state_estimated", self._x)
        self.DeclareStateOutputPort("status", self._status)

    # ------------------------------------------------------------- helpers
    @property
    def bus(self) -> IcsBus | None:
        return self._bus

    def close(self) -> None:
        """Close the bus if this system opened it."""
        if self._own_bus and self._bus is not None:
            self._bus.close()
            self._bus = None

    def _ensure_bus(self) -> IcsBus:
        if self._bus is None:
            c = self._config
            self._bus = IcsBus(c.port, c.baudrate, timeout_s=c.timeout_s,
                               eeprom_timeout_s=c.eeprom_timeout_s, retries=c.retries,
                               low_latency=c.low_latency)
            self._limits_set = False
        if not getattr(self, "_limits_set", False):
            for sid, (lo, hi) in zip(self._ids, self._limits_ics):
                self._bus.set_limits(sid, lo, hi)
            self._limits_set = True
        return self._bus

    def _capture(self, j: int, status: ServoStatus) -> float | None:
        """capture_and_hold servo j (and apply configured stretch/speed); its angle or None."""
        bus, sid, c = self._bus, self._ids[j], self._config
        try:
            if c.stretch:
                bus.write_parameter(sid, "stretch", c.stretch[j])
            if c.speed:
                bus.write_parameter(sid, "speed", c.speed[j])
            counts = bus.capture_and_hold(sid)
        except _BUS_ERRORS as e:
            status.last_error = f"soft start of joint `{JOINT_NAMES[j]}` (servo {sid}): {e}"
            return None
        return self._maps[j].to_rad(counts)

    def _fill_health(self, status: ServoStatus, window: _Window | None = None) -> None:
        for j, sid in enumerate(self._ids):
            status.health[j] = self._bus.health(sid) if self._bus is not None else ServoHealth()
        if window is not None and window.n:
            misses, durations = window.recent()
            for j, f in enumerate(misses.mean(axis=0)):
                status.health[j].recent_miss_fraction = float(f)
            status.update_duration_s = float(durations.mean())

    def _latch(self, status: ServoStatus, t: float, reason: str) -> None:
        """Latch the configured safe stop now; record when, and how long after a good reply."""
        c = self._config
        status.mode = f"safe_stop_{c.safe_stop}"
        status.safe_stop_time_s = t
        good = [h.last_good_s for h in status.health if not math.isnan(h.last_good_s)]
        status.safe_stop_latency_s = _perf() - max(good) if good else math.nan
        status.last_error = f"safe stop ({c.safe_stop}) {reason}"
        logger.error("%s", status.last_error)

    def _check_rate(self, window: _Window, status: ServoStatus) -> None:
        """Warn (at most every RATE_WARNING_INTERVAL_S) while updates outlast the period."""
        frac = self._config.min_rate_fraction
        _, durations = window.recent()
        if frac <= 0 or len(durations) < min(10, len(window.durations_s)):
            return
        mean = float(durations.mean())
        now = _perf()
        if mean * frac > self._dt and now - window.warned_at_s >= self.RATE_WARNING_INTERVAL_S:
            window.warned_at_s = now
            misses, _ = window.recent()
            logger.warning(
                "the servo loop cannot keep its rate: its last %d updates took %.1f ms each "
                "(%d failed servo transactions), so it runs at %.1f Hz or less, not %.0f Hz "
                "(period_s %g); mode %s", len(durations), mean * 1e3, int(misses.sum()),
                1.0 / mean, 1.0 / self._dt, self._dt, status.mode)

    # -------------------------------------------------------------- events
    def _initialize(self, context, state):
        t = context.get_time()
        status = ServoStatus(backend="ics", mode="starting", time_s=t,
                             measured_time_s=[-math.inf] * NUM_JOINTS)
        self._ensure_bus()  # a port that cannot be opened is a clear error at start
        ramp = np.array(context.get_discrete_state(self._ramp).value())
        q = np.array(context.get_discrete_state(self._q).value())
        for j in range(NUM_JOINTS):
            qj = self._capture(j, status)
            if qj is not None:
                q[j] = qj
                status.measured_time_s[j] = t
                ramp[j], ramp[NUM_JOINTS + j], ramp[2 * NUM_JOINTS + j] = t, qj, 1.0
        cmd = np.clip(q, self._robot.lower, self._robot.upper)
        if ramp[2 * NUM_JOINTS:].all():
            status.mode = "running"
        self._fill_health(status)
        state.get_mutable_discrete_state(self._cmd).set_value(cmd)
        state.get_mutable_discrete_state(self._q).set_value(q)
        state.get_mutable_discrete_state(self._x).set_value(np.concatenate([q, np.zeros(5)]))
        state.get_mutable_discrete_state(self._ramp).set_value(ramp)
        state.get_mutable_abstract_state(self._status).set_value(status)
        return EventStatus.Succeeded()

    def _update(self, context, state):
        try:
            self._do_update(context, state)
        except Exception as e:  # the control loop never dies
            logger.exception("IcsServoInterface update failed")
            status = copy.deepcopy(context.get_abstract_state(self._status).get_value())
            status.last_error = f"unexpected error in the servo update: {e!r}"
            status.mode = status.mode if status.safe_stop else "holding"
            state.get_mutable_abstract_state(self._status).set_value(status)
        return EventStatus.Succeeded()

    def _at_once(self, context):
        """Per-step publish: the free request (:meth:`_free_at_once`) or else the 待て's
        brake command (:meth:`_halt_at_once`) on the bus now."""
        if self._free_in.HasValue(context) and self._free_in.Eval(context)[0] > 0.5:
            return self._free_at_once(context)
        if self._halt_in.HasValue(context) and self._halt_in.Eval(context)[0] > 0.5:
            return self._halt_at_once(context)
        return EventStatus.DidNothing()

    def _free_at_once(self, context):
        """While ``free`` is asked and the last update did not free the servos yet, send
        every servo the ICS free command now. Nothing is stored (a publish changes no
        state): the next update frees them again, records the replies and sets the mode;
        a failed transaction is the update's to count."""
        status = context.get_abstract_state(self._status).get_value()
        bus = self._bus
        if status.mode == "free" or status.safe_stop or bus is None or bus.lost is not None:
            return EventStatus.DidNothing()
        return self._send_at_once(lambda j: bus.free(self._ids[j]), "free")

    def _halt_at_once(self, context):
        """While ``halt`` is asked and ``position`` (the brake command) is not the last
        command the update sent, send it to every servo now -- only when the next update
        would send exactly it: running, every servo captured and its soft start over, and
        the command within the limits (a refused one is the update's to count). Nothing
        is stored: the next update sends the same command and records it."""
        status = context.get_abstract_state(self._status).get_value()
        bus = self._bus
        if (status.mode != "running" or status.safe_stop or bus is None
                or bus.lost is not None or not self.get_input_port(0).HasValue(context)):
            return EventStatus.DidNothing()
        n = NUM_JOINTS
        ramp = context.get_discrete_state(self._ramp).value()
        r = self._config.soft_start_ramp_s
        if not ramp[2 * n:].all() or (r > 0 and context.get_time() - ramp[:n].max() < r):
            return EventStatus.DidNothing()
        q_in = np.array(self.get_input_port(0).Eval(context), dtype=float)
        cmd = context.get_discrete_state(self._cmd).value()
        if np.array_equal(q_in, cmd):
            return EventStatus.DidNothing()
        try:
            self._robot.check_command(q_in, source="IcsServoInterface input `position`")
        except JointLimitError:
            return EventStatus.DidNothing()
        return self._send_at_once(
            lambda j: bus.set_position(self._ids[j], self._maps[j].to_ics(q_in[j])), "halt")

    def _send_at_once(self, send, what: str):
        for j in range(NUM_JOINTS):
            try:
                send(j)
            except (_BUS_ERRORS + (JointLimitError,)) as e:
                logger.warning("%s at once: servo %d: %s (the next update tries again)",
                               what, self._ids[j], e)
            except Exception:  # the control loop never dies
                logger.exception("IcsServoInterface %s at once failed", what)
                break
        return EventStatus.Succeeded()

    def _do_update(self, context, state):
        t_start = _perf()
        n = NUM_JOINTS
        c = self._config
        status: ServoStatus = copy.deepcopy(context.get_abstract_state(self._status).get_value())
        window: _Window = copy.deepcopy(context.get_abstract_state(self._window).get_value())
        cmd_prev = np.array(context.get_discrete_state(self._cmd).value())
        q_prev = np.array(context.get_discrete_state(self._q).value())
        x_prev = np.array(context.get_discrete_state(self._x).value())
        ramp = np.array(context.get_discrete_state(self._ramp).value())
        t = context.get_time()
        bus = self._ensure_bus()
        safe = status.safe_stop
        lost = bus.lost
        attempted = np.zeros(n, dtype=bool)
        limp = self._free_in.HasValue(context) and self._free_in.Eval(context)[0] > 0.5
        if limp:      # captured again (soft start) once the free request ends
            ramp[2 * n:] = 0.0

        # 1. what to send
        for j in range(n):  # servos that missed the soft start
            if not ramp[2 * n + j] and not safe and not limp and lost is None:
                attempted[j] = True
                qj = self._capture(j, status)
                if qj is not None:
                    ramp[j], ramp[n + j], ramp[2 * n + j] = t, qj, 1.0
                    cmd_prev[j] = min(max(qj, self._robot.lower[j]), self._robot.upper[j])
                lost = bus.lost
        captured = ramp[2 * n:].astype(bool)
        target = cmd_prev.copy()
        if not safe and not limp and status.mode != "holding":
            q_in = None
            if self.get_input_port(0).HasValue(context):
                q_in = np.array(self.get_input_port(0).Eval(context), dtype=float)
            try:
                if q_in is None:
                    raise JointLimitError("input `position` is not connected; holding")
                self._robot.check_command(q_in, source="IcsServoInterface input `position`")
            except JointLimitError as e:
                status.rejected_commands += 1
                status.last_error = str(e)
            else:
                for j in range(n):
                    r = c.soft_start_ramp_s
                    a = 1.0 if r <= 0 else min(1.0, max(0.0, (t - ramp[j]) / r))
                    target[j] = q_in[j] if a >= 1.0 else ramp[n + j] + a * (q_in[j] - ramp[n + j])

        # 2. send it, read the replies (nothing once the port is lost)
        q = q_prev.copy()
        fresh = np.zeros(n, dtype=bool)
        cmd = cmd_prev.copy()
        free = status.mode == "safe_stop_free" or limp
        for j in range(n):
            if not (captured[j] or free) or lost is not None:
                continue
            sid, m = self._ids[j], self._maps[j]
            attempted[j] = True
            try:
                if free:
                    counts = bus.free(sid)
                else:
                    counts = bus.set_position(sid, m.to_ics(target[j]))
                    cmd[j] = target[j]
            except JointLimitError as e:  # the bus's own guard (should not happen)
                status.rejected_commands += 1
                status.last_error = str(e)
                continue
            except _BUS_ERRORS as e:
                status.last_error = (f"safe stop ({c.safe_stop}); " if safe else "") + \
                    f"joint `{JOINT_NAMES[j]}` (servo {sid}): {e}"
                lost = bus.lost
                continue
            q[j] = m.to_rad(counts)
            fresh[j] = True
            status.measured_time_s[j] = t

        # 3. fault policy
        self._fill_health(status)
        window.record(attempted & ~fresh, _perf() - t_start)
        misses, _ = window.recent()
        missed = misses.sum(axis=0)
        allowed = int(math.floor(c.max_miss_fraction * c.miss_window_updates + 1e-9))
        worst = max(h.consecutive_failures for h in status.health)
        if not status.safe_stop:
            if lost is not None:
                self._latch(status, t, f"at once: the servo port failed ({lost}); no command "
                                       f"can be sent, the servos keep their last one")
            elif worst >= c.max_consecutive_failures:
                self._latch(status, t, f"after {worst} consecutive failures: "
                                       f"{status.last_error}")
            elif missed.max() > allowed:
                j = int(np.argmax(missed))
                self._latch(status, t, (
                    f"after {missed[j]} of the last {len(misses)} updates of joint "
                    f"`{JOINT_NAMES[j]}` (servo {self._ids[j]}) failed (more than "
                    f"max_miss_fraction {c.max_miss_fraction:g} of {c.miss_window_updates}): "
                    f"{status.last_error}"))
            elif limp:
                status.mode = "free"
            elif not fresh[captured].all() or not captured.all():
                status.mode = "holding" if captured.all() else "starting"
            else:
                status.mode = "running"
            if status.mode == "safe_stop_free" and lost is None:  # torque off now, all
                for j in range(n):
                    try:
                        q[j] = self._maps[j].to_rad(bus.free(self._ids[j]))
                        fresh[j] = True
                        status.measured_time_s[j] = t
                    except _BUS_ERRORS as e:
                        status.last_error += f"; freeing joint `{JOINT_NAMES[j]}`: {e}"
        status.updates += 1
        status.time_s = t
        self._fill_health(status, window)
        self._check_rate(window, status)

        # 4. state estimate
        v = x_prev[n:].copy()
        raw = (q - q_prev) / self._dt
        v[fresh] += self._alpha * (raw[fresh] - v[fresh])
        state.get_mutable_discrete_state(self._cmd).set_value(cmd)
        state.get_mutable_discrete_state(self._q).set_value(q)
        state.get_mutable_discrete_state(self._x).set_value(np.concatenate([q, v]))
        state.get_mutable_discrete_state(self._ramp).set_value(ramp)
        state.get_mutable_abstract_state(self._status).set_value(status)
        state.get_mutable_abstract_state(self._window).set_value(window)


def add_ics_servo_interface(builder: DiagramBuilder, config: IcsServos,
                            robot: RobotParams) -> IcsServoInterface:
    """Add an IcsServoInterface (opening config.port at initialization) to builder."""
    system = builder.AddSystem(IcsServoInterface(config, robot))
    system.set_name("ics_servo_interface")
    return system
