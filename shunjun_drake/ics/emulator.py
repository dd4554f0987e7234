"""A byte-exact KONDO ICS servo-bus emulator on a real pseudo-terminal.

The emulator owns the master side of a ``pty.openpty()`` pair (raw mode) and
plays the Dual USB adapter plus a chain of servos: it writes back every byte
the host sends (the adapter's loop-back echo) and then answers as the
addressed servo would, or stays silent where a real one would (unknown IDs,
SC 5 on an ICS 3.5 servo, a malformed EEPROM image). Clients open
:attr:`IcsEmulator.port` with pyserial like a real ``/dev/ttyUSB0``.

Each :class:`EmulatedServo` acts on a position command after its response
delay, then runs toward the target no faster than its speed (by default the
rated no-load speed of servos.md section 2) scaled by its speed parameter / 127,
speeding up and braking at its acceleration limit (servo_model.advance; by
default at once), and does not move while free, so position replies track a
trajectory the way the hardware does. :func:`default_servos` takes the
per-joint values from a :class:`~shunjun_drake.servo_model.ServoDynamics`
(`shunjun servo emulate --dynamics FILE`), so that identification can be
tested against known values. Motion follows the wall clock by default;
``clock`` can make it follow a simulation's time instead (a
:class:`SteppedClock`), so that tracking does not depend on how fast the host
runs (reply delays stay wall-clock: they are what the bus waits for).
A free servo can be moved "by hand" (``hand``, :meth:`IcsEmulator.move_by_hand`):
its replies then report where the hand put it (teach and replay).

Faults (:data:`FAULTS`) are injected on demand (:meth:`IcsEmulator.inject`)
or at random with ``fault_rate`` drawn from a seeded ``np.random.Generator``;
:attr:`IcsEmulator.faults` counts them by kind.

``byte_log`` writes every command the emulator receives, one line each, as
``TIME HEX`` with TIME the system-wide monotonic clock (``time.monotonic``,
the same in every process) when its last byte arrived: what the servos were
sent and when, for figures read from the bus itself (:func:`read_byte_log`).

A client may close and reopen the pty at any rate, parity and timeout, as
often as it likes. The pty quirk behind that promise (ics-protocol.md
section 12): a Linux pty drops PARENB, and glibc's ``tcsetattr`` then fails
with EINVAL when nothing else it asked for changed -- so a client asking
for the settings the pty already holds (a second open at the same rate, a
new timeout) is refused. The emulator therefore *parks* the line: whenever
it finds the slave at a client's settings it moves the slave's speed to 50
baud (:meth:`IcsEmulator.reset_line`), which no client asks for and which
means nothing on a pty. It looks before it answers any command (so after a
transaction the line is parked before the client sees the reply) and every
``line_check_s`` while idle; a client that reconfigures twice with no
command between and within that time may still meet the quirk.
:class:`~.bus.IcsBus` also tolerates it by itself.
"""

from __future__ import annotations

import collections
import heapq
import logging
import math
import os
import pty
import select
import termios
import threading
import time
import tty
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from pydrake.systems.framework import EventStatus

from shunjun_drake.ics import protocol as P
from shunjun_drake.servo_model import ServoDynamics, advance

logger = logging.getLogger(__name__)

FAULTS = ("drop_byte", "corrupt_byte", "late", "no_reply", "wrong_id", "reset_free")

#: Slave speeds of a parked line (see reset_line): rates no ICS client asks for.
_PARKED = (termios.B50, termios.B75)


def default_eeprom(servo_id: int, stretch: int = 60, speed: int = 127,
                   lower_ics: int = P.POSITION_MIN_ICS, upper_ics: int = P.POSITION_MAX_ICS,
                   baudrate: int = 1250000) -> list[int]:
    """A plausible factory EEPROM image (64 nibbles) for servo_id."""
    nib = [0] * P.EEPROM_NIBBLES
    nib[0], nib[1] = 0x5, 0xA
    img = P.EepromImage.from_nibbles(nib)
    img.stretch, img.speed, img.punch, img.dead_band = stretch, speed, 1, 2
    img.damping, img.safe_timer, img.flags = 40, 250, P.FLAG_PWMINH
    img.upper_limit_ics, img.lower_limit_ics = upper_ics, lower_ics
    img.baud_code = P.EEPROM_BAUD_CODES[baudrate]
    img.temperature_limit, img.current_limit = 80, 63
    img.response, img.user_offset, img.id = 1, 0, servo_id
    img.stretch1, img.stretch2, img.stretch3 = stretch, stretch, stretch
    return img.to_nibbles()


@dataclass
class EmulatedServo:
    """State of one emulated servo. Positions in counts."""
    id: int
    # No-load speed at speed parameter 127 [rad/s].
    max_speed_rad_s: float = 6.16
    # Acceleration limit [rad/s^2] (inf: full speed at once).
    acceleration_rad_s2: float = math.inf
    # Dead time from a position command to the servo acting on it [s].
    delay_s: float = 0.0
    position_ics: float = float(P.POSITION_NEUTRAL_ICS)
    velocity_ics_s: float = 0.0
    target_ics: int = P.POSITION_NEUTRAL_ICS
    # A servo powers up limp; a position command turns the torque on.
    free: bool = True
    stretch: int = 60
    speed: int = 127
    current_limit: int = 63
    temperature_limit: int = 80
    temperature_raw: int = 111
    eeprom: list[int] = field(default_factory=list)
    # "3.5" (silent on SC 5) or "3.6".
    ics_version: str = "3.5"
    _t: float = field(default=math.nan, repr=False)
    # Targets not yet acted on: (time due [s], counts), in order.
    _pending: collections.deque = field(default_factory=collections.deque, repr=False)

    def __post_init__(self):
        P.check_id(self.id)
        if not self.eeprom:
            self.eeprom = default_eeprom(self.id, self.stretch, self.speed)
        img = P.EepromImage.from_nibbles(self.eeprom)
        self.lower_ics, self.upper_ics = img.lower_limit_ics, img.upper_limit_ics

    def advance(self, now: float) -> None:
        """Move for the time since the last call, acting on each command when it is due."""
        if math.isnan(self._t) or now <= self._t:
            # the first call, or a clock started again (a new simulation): carry on from now
            back = 0.0 if math.isnan(self._t) else now - self._t
            self._pending = collections.deque((due + back, q) for due, q in self._pending)
            self._t = now
            return
        if self.free:
            self._t = now
            return
        while self._pending and self._pending[0][0] <= now:
            due, target = self._pending.popleft()
            self._run(due)
            self.target_ics = target
        self._run(now)

    def _run(self, t: float) -> None:
        if t > self._t:
            vmax = self.max_speed_rad_s * (self.speed / 127.0) * P.COUNTS_PER_RAD
            self.position_ics, self.velocity_ics_s = advance(
                self.position_ics, self.velocity_ics_s, self.target_ics, vmax,
                self.acceleration_rad_s2 * P.COUNTS_PER_RAD, t - self._t)
            self._t = t

    def command(self, now: float, target_ics: int) -> None:
        """A position command answered at `now` (after advance(now)): acted on after delay_s.
        A free servo holds where it is until then."""
        if self.free:
            self.free = False
            self.target_ics, self.velocity_ics_s = self.measured_ics, 0.0
        if self.delay_s > 0.0:
            self._pending.append((now + self.delay_s, target_ics))
        else:
            self.target_ics = target_ics

    def go_free(self) -> None:
        """Torque off at once: the servo stops where it is and forgets what was pending."""
        self.free = True
        self.velocity_ics_s = 0.0
        self._pending.clear()

    @property
    def measured_ics(self) -> int:
        return int(round(self.position_ics))

    def power_reset(self) -> None:
        """A brown-out: the servo restarts limp with its EEPROM's RAM values."""
        img = P.EepromImage.from_nibbles(self.eeprom)
        self.go_free()
        self.stretch, self.speed = img.stretch, img.speed
        self.current_limit, self.temperature_limit = img.current_limit, img.temperature_limit


def default_servos(ids=(0, 1, 2, 3, 4), dynamics: ServoDynamics | None = None
                   ) -> list[EmulatedServo]:
    """The Shunjun arm's five servos: joint j % 5's speed, acceleration and delay from
    `dynamics` (default: rated speeds, instant acceleration, no delay)."""
    d = (dynamics or ServoDynamics()).validate()
    return [EmulatedServo(id=i, max_speed_rad_s=d.speed_rad_s[j % 5],
                          acceleration_rad_s2=d.acceleration_rad_s2[j % 5],
                          delay_s=d.delay_s[j % 5]) for j, i in enumerate(ids)]


class SteppedClock:
    """A clock for ``IcsEmulator(clock=...)`` that moves only when told: set ``t`` [s], or
    :meth:`follow` a Simulator so that the emulated servos move in simulation time, and
    what they report does not depend on how fast a busy machine runs the loop."""

    def __init__(self, t: float = 0.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def follow(self, simulator) -> None:
        """Set ``t`` to the simulator's time after every step (before the next update)."""
        def monitor(context):
            self.t = context.get_time()
            return EventStatus.Succeeded()
        simulator.set_monitor(monitor)


class IcsEmulator:
    """ICS bus emulator on a pty; a context manager running a background thread.

    Args:
        servos: the servos on the bus (default: IDs 0..4 with Shunjun's speeds).
        fault_rate: probability that an answered command gets a random fault.
        fault_kinds: which faults the random draw picks from.
        seed: seed of the fault generator.
        late_s: delay of a "late" reply [s].
        reply_delay_s: turnaround added before every reply [s].
        eeprom_write_s: time an EEPROM write takes before its reply [s].
        id0_header_0x80: answer ID 0's position command with 0x80 (ICS 2.0
            compatibility at 115200).
        wire_baudrate: when set, each reply waits for the wire time of the
            command's echo and the reply at this rate (11 bits per byte), as
            on the real line; None answers at once (fastest).
        clock: the time the servos move by [s], read when a command is
            answered (default: the wall clock, ``time.perf_counter``).
        line_check_s: how often the idle emulator parks the line after a
            client configured it [s].
        hand: a person moving the arm: ``hand(servo_id, now) -> counts or None``,
            asked whenever a free servo answers (None: that servo is not held);
            see also :meth:`move_by_hand`.
        byte_log: a file to write every received command to (see the module
            docstring), or None.
    """

    def __init__(self, servos: list[EmulatedServo] | None = None, *, fault_rate: float = 0.0,
                 fault_kinds=FAULTS, seed: int = 0, late_s: float = 0.05,
                 reply_delay_s: float = 0.0, eeprom_write_s: float = 0.5,
                 id0_header_0x80: bool = False, wire_baudrate: int | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 line_check_s: float = 0.05,
                 hand: Callable[[int, float], float | None] | None = None,
                 byte_log=None):
        self.byte_log = byte_log
        self._byte_log = None
        self.servos: dict[int, EmulatedServo] = {}
        for s in (servos if servos is not None else default_servos()):
            self.servos[s.id] = s
        for k in fault_kinds:
            if k not in FAULTS:
                raise ValueError(f"unknown fault {k!r}; valid faults are {FAULTS}")
        self.fault_rate = float(fault_rate)
        self.fault_kinds = tuple(fault_kinds)
        self.rng = np.random.default_rng(seed)
        self.late_s = late_s
        self.reply_delay_s = reply_delay_s
        self.eeprom_write_s = eeprom_write_s
        self.id0_header_0x80 = id0_header_0x80
        self.wire_baudrate = wire_baudrate
        self.clock = clock
        self.hand = hand
        self.line_check_s = float(line_check_s)
        self.faults: collections.Counter = collections.Counter()
        self.commands = 0
        self._pending: collections.deque = collections.deque()  # (kind, servo_id or None)
        self._later: list = []  # heap of (due, seq, bytes)
        self._seq = 0
        self._lock = threading.Lock()
        self._cmd = bytearray()
        self._need = 0
        self._master = self._slave = None
        self._thread = None
        self._wake_r = self._wake_w = None
        self._running = False
        self.port = None

    # ---------------------------------------------------------------- life
    def start(self) -> "IcsEmulator":
        self._master, self._slave = pty.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self.reset_line()
        if self.byte_log is not None:
            self._byte_log = open(self.byte_log, "w", buffering=1)
        self._wake_r, self._wake_w = os.pipe()
        self._running = True
        self._thread = threading.Thread(target=self._loop, name="ics-emulator", daemon=True)
        self._thread.start()
        logger.info("ICS emulator on %s with servos %s", self.port, sorted(self.servos))
        return self

    def stop(self) -> None:
        if not self._running:
            return
        self._running = False
        os.write(self._wake_w, b"x")
        self._thread.join(2.0)
        if self._byte_log is not None:
            self._byte_log.close()
            self._byte_log = None
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> "IcsEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def reset_line(self) -> None:
        """Park the line: the slave's speed to 50 baud (75 if a client asked for 50).

        Only the speed changes (it has no effect on a pty), so a client that has
        the port open keeps working; any client settings differ from the parked
        ones, so the client's next ``tcsetattr`` changes something and succeeds.
        """
        try:
            a = termios.tcgetattr(self._master)  # a pty master's termios are the slave's
        except termios.error as e:
            logger.debug("reset_line: %s", e)
            return
        if a[4] in _PARKED and a[5] == a[4]:
            return
        a[4] = a[5] = termios.B75 if a[4] == termios.B50 else termios.B50
        try:
            termios.tcsetattr(self._master, termios.TCSANOW, a)
        except termios.error as e:
            logger.debug("reset_line: %s", e)

    def move_by_hand(self, servo_id: int, position_ics: float) -> None:
        """A person turns a free servo to position_ics [counts] (a servo under torque
        resists: refused with ValueError)."""
        with self._lock:
            s = self.servos[servo_id]
            if not s.free:
                raise ValueError(f"servo {servo_id} holds its position (torque on); free it "
                                 f"before moving it by hand")
            s.position_ics = float(min(max(position_ics, P.POSITION_MIN_ICS),
                                       P.POSITION_MAX_ICS))

    # -------------------------------------------------------------- faults
    def inject(self, kind: str, count: int = 1, servo_id: int | None = None) -> None:
        """Apply fault `kind` to the next `count` answered commands (of servo_id, if given)."""
        if kind not in FAULTS:
            raise ValueError(f"unknown fault {kind!r}; valid faults are {FAULTS}")
        with self._lock:
            for _ in range(count):
                self._pending.append((kind, servo_id))

    def _draw_fault_or_sag(self, servo: "EmulatedServo", servo_id: int) -> str | None:
        """This reply's fault; a voltage sag ("reset_free") is counted and applied here:
        the servo resets to free and sends nothing."""
        fault = self._draw_fault(servo_id)
        if fault == "reset_free":
            self.faults[fault] += 1
            servo.power_reset()
        return fault

    def _draw_fault(self, servo_id: int) -> str | None:
        if self._pending:
            with self._lock:
                for i, (kind, sid) in enumerate(self._pending):
                    if sid is None or sid == servo_id:
                        del self._pending[i]
                        return kind
        if self.fault_rate > 0.0 and self.rng.random() < self.fault_rate:
            return self.fault_kinds[int(self.rng.integers(len(self.fault_kinds)))]
        return None

    # ---------------------------------------------------------------- loop
    def _loop(self) -> None:
        master, wake = self._master, self._wake_r
        rlist = (master, wake)
        while self._running:
            timeout = self.line_check_s
            if self._later:
                timeout = min(timeout, max(0.0, self._later[0][0] - time.perf_counter()))
            try:
                r, _, _ = select.select(rlist, (), (), timeout)
            except (OSError, ValueError):
                break
            self.reset_line()
            if master in r:
                try:
                    data = os.read(master, 4096)
                except OSError:  # EIO: no client has the slave open; keep serving
                    time.sleep(0.001)
                    continue
                out = self._process(data)
                if out:
                    self._write(out)
            if self._later:
                now = time.perf_counter()
                while self._later and self._later[0][0] <= now:
                    self._write(heapq.heappop(self._later)[2])

    def _write(self, out) -> None:
        try:
            os.write(self._master, out)
        except OSError as e:
            logger.debug("emulator write: %s", e)

    def _later_write(self, delay: float, data: bytes) -> None:
        self._seq += 1
        heapq.heappush(self._later, (time.perf_counter() + delay, self._seq, bytes(data)))

    def _process(self, data: bytes) -> bytearray:
        """Echo every byte; frame commands by bit 7 and the length table; answer them."""
        out = bytearray()
        cmd = self._cmd
        for b in data:
            out.append(b)  # the adapter's loop-back
            if b & 0x80:
                cmd.clear()
                cmd.append(b)
                self._need = P.command_length(b) or 0
            elif cmd:
                cmd.append(b)
                if len(cmd) == 2 and (cmd[0] & 0xE0) == P.CMD_WRITE:
                    self._need = P.command_length(cmd[0], cmd[1])
            else:
                continue  # a stray data byte: nobody answers
            if self._need and len(cmd) == self._need:
                c = bytes(cmd)
                cmd.clear()
                self._need = 0
                self.commands += 1
                if self._byte_log is not None:
                    self._byte_log.write(f"{time.monotonic():.6f} {c.hex()}\n")
                self._answer(c, out)
        return out

    def _answer(self, c: bytes, out: bytearray) -> None:
        kind = c[0] & 0xE0
        if kind == P.CMD_ID:
            return self._answer_id(c, out)
        sid = c[0] & 0x1F
        s = self.servos.get(sid)
        if s is None:
            return  # unknown ID: silence
        now = self.clock()
        s.advance(now)
        if s.free and self.hand is not None:
            held = self.hand(sid, now)
            if held is not None:
                s.position_ics = float(min(max(held, P.POSITION_MIN_ICS), P.POSITION_MAX_ICS))
        delay = self.reply_delay_s
        if kind == P.CMD_POSITION:
            pos = (c[1] << 7) | c[2]
            if pos != P.POSITION_FREE_ICS and not P.POSITION_MIN_ICS <= pos <= P.POSITION_MAX_ICS:
                return  # not a valid ICS 3.5 position: stay silent
            fault = self._draw_fault_or_sag(s, sid)
            if fault == "reset_free":
                return
            if pos == P.POSITION_FREE_ICS:
                s.go_free()
            else:
                s.command(now, min(max(pos, s.lower_ics), s.upper_ics))
            m = s.measured_ics
            head = 0x80 if (sid == 0 and self.id0_header_0x80) else sid
            reply = bytes((head, (m >> 7) & 0x7F, m & 0x7F))
        elif kind == P.CMD_READ:
            sc = c[1]
            if sc == P.SC_TCH and s.ics_version == "3.5":
                return
            fault = self._draw_fault_or_sag(s, sid)
            if fault == "reset_free":
                return
            if sc == P.SC_EEPROM:
                reply = bytes((0x20 | sid, 0, *s.eeprom))
            elif sc == P.SC_TCH:
                m = s.measured_ics
                reply = bytes((0x20 | sid, sc, (m >> 7) & 0x7F, m & 0x7F))
            elif sc in (1, 2, 3, 4):
                value = {1: s.stretch, 2: s.speed, 3: 0 if s.free else 2,
                         4: s.temperature_raw}[sc]
                reply = bytes((0x20 | sid, sc, value))
            else:
                return
        else:  # write
            sc = c[1]
            fault = self._draw_fault_or_sag(s, sid)
            if fault == "reset_free":
                return
            if sc == P.SC_EEPROM:
                nib = list(c[2:])
                if nib[0] != 0x5 or nib[1] != 0xA or any(x > 15 for x in nib):
                    return  # a bad image: a careful servo ignores it
                self._apply_eeprom(s, nib)
                reply = bytes((0x40 | s.id, 0))
                delay += self.eeprom_write_s
            elif sc in P.WRITE_RANGES:
                lo, hi = P.WRITE_RANGES[sc]
                v = c[2]
                if not lo <= v <= hi:
                    return
                if sc == 1:
                    s.stretch = v
                elif sc == 2:
                    s.speed = v
                elif sc == 3:
                    s.current_limit = v
                else:
                    s.temperature_limit = v
                reply = bytes((0x40 | sid, sc, v))
            else:
                return
        self._emit(reply, fault, sid, out, delay)

    def _emit(self, reply: bytes, fault, sid, out: bytearray, delay: float) -> None:
        if fault is not None:
            self.faults[fault] += 1
            reply = bytearray(reply)
            if fault == "no_reply":
                return
            if fault == "wrong_id":
                other = (sid + 1 + int(self.rng.integers(31))) % 32
                reply[0] = (reply[0] & 0xE0) | other
            elif fault in ("drop_byte", "corrupt_byte"):
                # the last echo byte or any reply byte
                i = int(self.rng.integers(len(reply) + 1)) - 1
                if fault == "drop_byte":
                    if i < 0:
                        out.pop()
                    else:
                        del reply[i]
                elif i < 0:
                    out[-1] ^= 0x80
                else:
                    reply[i] ^= 0x80
            elif fault == "late":
                delay += self.late_s
        if self.wire_baudrate:
            delay += P.wire_time_s(P.command_length(0x80 | sid) + len(reply), self.wire_baudrate) \
                if reply else 0.0
        if delay > 0.0:
            # what was echoed so far goes now, the reply after the delay
            self._write(bytes(out))
            out.clear()
            self._later_write(delay, reply)
        else:
            out += reply

    def _apply_eeprom(self, s: EmulatedServo, nib: list[int]) -> None:
        img = P.EepromImage.from_nibbles(nib)
        s.eeprom = list(nib)
        s.lower_ics, s.upper_ics = img.lower_limit_ics, img.upper_limit_ics
        s.stretch, s.speed = max(1, min(127, img.stretch)), max(1, min(127, img.speed))
        if img.id != s.id and 0 <= img.id <= 31:
            del self.servos[s.id]
            s.id = img.id
            self.servos[s.id] = s

    def _answer_id(self, c: bytes, out: bytearray) -> None:
        if not self.servos:
            return
        if c[1:] == b"\x00\x00\x00" and c[0] == 0xFF:  # read
            ids = list(self.servos)
        elif c[1:] == b"\x01\x01\x01":  # write: renumbers every servo on the bus
            new = c[0] & 0x1F
            servos = list(self.servos.values())
            self.servos.clear()
            for s in servos:
                s.id = new
                img = P.EepromImage.from_nibbles(s.eeprom)
                img.id = new
                s.eeprom = img.to_nibbles()
            self.servos[new] = servos[-1]  # they now all answer as one
            self._collided = len(servos) > 1
            ids = [new] * len(servos)
        else:
            return
        b = 0xFF
        for i in ids:  # several talkers: the bytes collide (wired-AND)
            b &= 0xE0 | i
        out.append(b)


def read_byte_log(path) -> list[tuple[float, bytes]]:
    """The (monotonic time [s], command bytes) an emulator's ``byte_log`` holds, in order."""
    out = []
    with open(path) as f:
        for line in f:
            t, _, data = line.partition(" ")
            out.append((float(t), bytes.fromhex(data.strip())))
    return out
