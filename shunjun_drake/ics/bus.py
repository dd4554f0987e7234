"""IcsBus: one pyserial port to a chain of KONDO ICS servos (Dual USB adapter).

One transaction is one ``write`` of the whole command and one read of
``echo + reply`` against a wall-clock deadline, computed from the baud rate
(11 bits per byte) plus a turnaround margin. The echo is compared in full;
the reply is validated by :mod:`.protocol`. Timeouts and bad replies are
retried a bounded number of times and counted per servo
(:class:`~shunjun_drake.servo_status.ServoHealth`), every failed attempt
by its cause. Every method is thread-safe (one lock per bus).

A reply that comes after the bus gave up on it (a *stray*) must not be taken
for the answer to a later command: every exchange first drains what is
pending, reads everything that arrives (more than echo + reply is rejected as
"extra bytes"), and while a stray may still be on its way (for
``stray_guard_s`` after an attempt whose reply did not come) it lingers after
the reply for a quiet interval, or, for the command whose reply is missing
(same command byte: a stray is indistinguishable from its answer) when the
reply did not follow its echo at once, until the deadline, so that the stray
shows as extra bytes instead of being decoded. (A reply that follows its
echo within the quiet interval is its own: the stray would have to come in
that instant, and then it is extra bytes too.) Extra bytes that are only
echoes of this command and replies equal to each other (an attempt answered
late, the same position twice) leave nothing to choose: that reply is taken.

A port that fails (unplugged adapter, emulator gone, closed) is not retried:
the bus is *lost* (:attr:`IcsBus.lost`) and every later command raises
ServoPortError at once, without touching the file descriptor again.

The port is opened by :mod:`.port` (8E1, raw, exclusive: a second host on
the same bus is refused with the name of the program that holds it).

Errors (all subclass builtins): :class:`ServoTimeoutError` (TimeoutError),
:class:`ServoEchoError` / :class:`ServoProtocolError` (OSError),
:class:`ServoPortError` (OSError), :class:`JointLimitError` (ValueError).
"""

from __future__ import annotations

import copy
import errno
import logging
import os
import select
import termios
import threading
import time
from typing import Callable, Iterable

import serial

from shunjun_drake.errors import (
    JointLimitError,
    ServoEchoError,
    ServoPortError,
    ServoProtocolError,
    ServoTimeoutError,
    ServoValueError,
)
from shunjun_drake.ics import protocol as P
from shunjun_drake.ics.port import hung_up, open_port, set_baudrate
from shunjun_drake.servo_status import ServoHealth

logger = logging.getLogger(__name__)

_perf = time.perf_counter


class IcsBus:
    """A KONDO ICS servo bus over pyserial.

    Args:
        port: a device path, any pyserial URL (``serial_for_url``), or an
            already-configured ``serial.SerialBase``.
        baudrate: 115200, 625000 or 1250000.
        timeout_s: reply margin beyond the wire time for normal commands [s].
        eeprom_timeout_s: reply margin for EEPROM and ID commands [s].
        retries: extra attempts after a timeout or bad reply.
        limits_ics: per servo ID, the (lower, upper) counts it may be sent;
            anything else raises JointLimitError. IDs not listed get the ICS
            range 3500..11500.
        low_latency: ask the driver for the 1 ms FTDI latency timer.
        stray_guard_s: how long after an attempt whose reply did not come a
            stray reply is guarded against [s] (default: twice timeout_s).
    """

    def __init__(self, port, baudrate: int = 1250000, *, timeout_s: float = 0.02,
                 eeprom_timeout_s: float = 1.0, retries: int = 1,
                 limits_ics: dict[int, tuple[int, int]] | None = None,
                 low_latency: bool = True, stray_guard_s: float | None = None):
        if baudrate not in P.BAUDRATES:
            raise ServoValueError(f"baud rate {baudrate!r} is not an ICS rate "
                                  f"{list(P.BAUDRATES)}; run `shunjun servo probe` to find it")
        if retries < 0:
            raise ServoValueError(f"retries must be >= 0, got {retries}")
        self.baudrate = baudrate
        self.timeout_s = float(timeout_s)
        self.eeprom_timeout_s = float(eeprom_timeout_s)
        self.retries = int(retries)
        self.stray_guard_s = 2.0 * self.timeout_s if stray_guard_s is None else stray_guard_s
        self._stray: tuple[int, float] | None = None  # (command byte, guarded until)
        self._limits: dict[int, tuple[int, int]] = {}
        for sid, (lo, hi) in (limits_ics or {}).items():
            self.set_limits(sid, lo, hi)
        self._health: dict[int, ServoHealth] = {}
        self._lock = threading.RLock()
        self._lost: ServoPortError | None = None
        self._byte_s = P.BITS_PER_BYTE / baudrate
        if isinstance(port, serial.SerialBase):
            self._ser = port
            self.url = getattr(port, "portstr", None) or str(port.port)
            set_baudrate(self._ser, baudrate, self.url)
        else:
            self.url = str(port)
            self._ser = open_port(self.url, baudrate)
        if low_latency and hasattr(self._ser, "set_low_latency_mode"):
            try:
                self._ser.set_low_latency_mode(True)
            except (OSError, ValueError, NotImplementedError, AttributeError, termios.error):
                logger.debug("%s: low-latency mode not supported (fine on a pty)", self.url)
        try:
            self._fd = self._ser.fileno()
        except (AttributeError, NotImplementedError, serial.SerialException, OSError):
            self._fd = None  # loop://, socket:// ...: use the pyserial API

    # ------------------------------------------------------------------ port
    def set_baudrate(self, baudrate: int) -> None:
        """Switch the host side to another ICS baud rate."""
        if baudrate not in P.BAUDRATES:
            raise ServoValueError(f"baud rate {baudrate!r} is not one of {list(P.BAUDRATES)}")
        with self._lock:
            set_baudrate(self._ser, baudrate, self.url)
            self.baudrate = baudrate
            self._byte_s = P.BITS_PER_BYTE / baudrate

    def close(self) -> None:
        """Close the port (and release its lock); later commands raise ServoPortError."""
        with self._lock:
            self._fd = None  # the number may be reused by another file at once
            if self._lost is None:
                self._lost = ServoPortError(f"{self.url}: the port was closed by this program")
            try:
                self._ser.close()
            except (OSError, serial.SerialException):
                pass

    @property
    def lost(self) -> ServoPortError | None:
        """The error that lost the port (failed or closed), None while it works."""
        return self._lost

    def __enter__(self) -> "IcsBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------- bookkeeping
    def set_limits(self, servo_id: int, lower_ics: int, upper_ics: int) -> None:
        """Counts servo_id may be commanded to; anything outside raises JointLimitError."""
        P.check_id(servo_id)
        if not P.POSITION_MIN_ICS <= lower_ics <= upper_ics <= P.POSITION_MAX_ICS:
            raise ServoValueError(f"servo {servo_id}: limits [{lower_ics}, {upper_ics}] must lie "
                                  f"within {P.POSITION_MIN_ICS}..{P.POSITION_MAX_ICS}")
        self._limits[servo_id] = (int(lower_ics), int(upper_ics))

    def limits(self, servo_id: int) -> tuple[int, int]:
        return self._limits.get(servo_id, (P.POSITION_MIN_ICS, P.POSITION_MAX_ICS))

    def health(self, servo_id: int) -> ServoHealth:
        """A copy of the counters of servo_id."""
        with self._lock:
            return copy.copy(self._health.setdefault(servo_id, ServoHealth()))

    def _h(self, servo_id: int) -> ServoHealth:
        h = self._health.get(servo_id)
        if h is None:
            h = self._health[servo_id] = ServoHealth()
        return h

    # ---------------------------------------------------------- transaction
    def _exchange(self, tx: bytes, n_reply: int, margin_s: float,
                  linger: tuple[float, float] = (0.0, 0.0)) -> tuple[bytearray, int]:
        """Drain, write tx, read echo + reply until the deadline.

        Everything that arrives is read (more than echo + reply is returned
        for the caller to reject); once echo + reply are in, reading goes on
        (within the deadline) for ``linger[0]`` more when the reply came within
        that long of its echo, else for ``linger[1]``. Returns (what came, how
        many stale bytes were drained before the write).
        """
        n = len(tx) + n_reply
        fd = self._fd
        if fd is not None:
            try:
                stale = 0
                for _ in range(64):  # bounded: a flooding line is the caller's next error
                    if not select.select((fd,), (), (), 0)[0]:
                        break
                    chunk = os.read(fd, 4096)
                    if not chunk:
                        break
                    stale += len(chunk)
                termios.tcflush(fd, termios.TCIFLUSH)
                sent = os.write(fd, tx)
                while sent < len(tx):
                    select.select([], [fd], [], margin_s)
                    sent += os.write(fd, tx[sent:])
                deadline = _perf() + (len(tx) + n_reply) * self._byte_s + margin_s
                end = deadline
                echo_s = None
                buf = bytearray()
                while True:
                    r, _, _ = select.select((fd,), (), (), max(0.0, end - _perf()))
                    if r:
                        chunk = os.read(fd, 4096)
                        # b"" is a hang-up (the pty's other end went away) or, with VMIN 0,
                        # bytes another reader of the port took first
                        if not chunk and hung_up(fd):
                            raise ServoPortError(f"{self.url}: the line hung up (adapter "
                                                 f"unplugged or emulator stopped)")
                        full = len(buf) >= n
                        buf += chunk
                        if echo_s is None and len(buf) >= len(tx):
                            echo_s = _perf()
                        if len(buf) > n:
                            return buf, stale
                        if len(buf) == n and not full:
                            linger_s = self._after_reply(linger, echo_s)
                            if linger_s <= 0.0:
                                return buf, stale
                            end = min(deadline, _perf() + linger_s)
                    elif _perf() >= end:
                        return buf, stale
            except BlockingIOError:
                return bytearray(), 0
            except (OSError, termios.error) as e:
                if isinstance(e, ServoPortError):
                    raise
                err = e.errno if isinstance(e, OSError) else (e.args or [None])[0]
                what = ("the line hung up (adapter unplugged or emulator stopped)"
                        if err == errno.EIO else "I/O error on the servo port")
                raise ServoPortError(f"{self.url}: {what}: {e}; check the cable and that the "
                                     f"adapter is still attached") from e
        ser = self._ser
        try:
            stale = ser.in_waiting
            ser.reset_input_buffer()
            ser.write(tx)
            deadline = _perf() + (len(tx) + n_reply) * self._byte_s + margin_s
            end = deadline
            echo_s = None
            buf = bytearray()
            while len(buf) <= n:
                chunk = ser.read(max(1, n - len(buf), ser.in_waiting))
                if chunk:
                    full = len(buf) >= n
                    buf += chunk
                    if echo_s is None and len(buf) >= len(tx):
                        echo_s = _perf()
                    if len(buf) > n:
                        break
                    if len(buf) == n and not full:
                        linger_s = self._after_reply(linger, echo_s)
                        if linger_s <= 0.0:
                            break
                        end = min(deadline, _perf() + linger_s)
                elif _perf() >= end:
                    break
                else:
                    time.sleep(min(1e-4, max(0.0, end - _perf())))
            return buf, stale
        except serial.SerialException as e:
            raise ServoPortError(f"{self.url}: I/O error on the servo port: {e}") from e

    def _quiet_s(self) -> float:
        """The quiet interval: a few bytes' wire time and a millisecond [s]."""
        return 4 * self._byte_s + 1e-3

    def _after_reply(self, linger: tuple[float, float], echo_s: float | None) -> float:
        """linger[0] for a reply that came within the quiet interval of its echo, else
        linger[1] (see :meth:`_exchange`)."""
        prompt = echo_s is not None and _perf() - echo_s <= self._quiet_s()
        return linger[0] if prompt else linger[1]

    def _linger(self, tx: bytes, margin_s: float) -> tuple[float, float]:
        """How long to listen past a complete reply (see :meth:`_exchange`): not at all
        when no stray is expected; a quiet interval, or for the command whose reply went
        missing, when its reply was slow to follow the echo, to the end of the margin."""
        if self._stray is None:
            return 0.0, 0.0
        cmd, until = self._stray
        left = until - _perf()
        if left <= 0.0:
            self._stray = None
            return 0.0, 0.0
        quiet = min(left, self._quiet_s())
        return quiet, (min(left, margin_s) if tx[0] == cmd else quiet)

    def transact(self, servo_id, tx: bytes, n_reply: int, decode: Callable[[bytes], object],
                 what: str, margin_s: float | None = None, retries: int | None = None):
        """One command with retries: returns decode(reply).

        Each failed attempt is counted by its cause; when every attempt fails
        the last attempt's typed error is raised, its message naming each
        attempt's cause. A port error ends the command at once and loses the
        bus (see :attr:`lost`).
        """
        if isinstance(servo_id, int):
            P.check_id(servo_id)
        margin = self.timeout_s if margin_s is None else margin_s
        attempts = 1 + (self.retries if retries is None else retries)
        n_tx = len(tx)
        with self._lock:
            h = self._h(servo_id) if isinstance(servo_id, int) else ServoHealth()
            h.transactions += 1
            err = None
            causes = []
            for attempt in range(attempts):
                if attempt:
                    h.retries += 1
                t0 = _perf()
                if self._lost is not None:
                    err = ServoPortError(f"servo {servo_id}: {what}: the port is lost: "
                                         f"{self._lost}")
                    h.port_errors += 1
                    causes.append("port lost")
                    break
                try:
                    rx, stale = self._exchange(tx, n_reply, margin, self._linger(tx, margin))
                except ServoPortError as e:
                    self._lost = err = e
                    h.port_errors += 1
                    causes.append("port error")
                    break
                if stale or len(rx) > n_tx + n_reply:
                    self._stray = None  # it has come: drained, or rejected below
                if len(rx) > n_tx + n_reply and rx[:n_tx] == tx:
                    same = _same_replies(bytes(rx[n_tx:]), tx, n_reply)
                    if same is not None:
                        rx = bytearray(tx + same)
                if len(rx) > n_tx + n_reply:
                    extra = len(rx) - n_tx - n_reply
                    err = ServoProtocolError(
                        f"servo {servo_id}: {what}: {extra} byte(s) more than echo + reply "
                        f"({bytes(rx).hex(' ')}): a late reply to an earlier command came "
                        f"in; retry, check power and cabling")
                    h.bad_replies += 1
                    causes.append(f"{extra} extra byte(s) (a late reply)")
                    continue
                if len(rx) == n_tx + n_reply and rx[:n_tx] == tx:
                    try:
                        value = decode(bytes(rx[n_tx:]))
                    except ServoProtocolError as e:
                        err = e
                        h.bad_replies += 1
                        causes.append(f"bad reply {bytes(rx[n_tx:]).hex(' ')}")
                        continue
                    now = _perf()
                    h.last_latency_s = now - t0
                    h.last_good_s = now
                    h.consecutive_failures = 0
                    return value
                err, cause = self._classify(servo_id, tx, rx, n_reply, what)
                if isinstance(err, ServoTimeoutError):
                    # its reply may still come: guard the next exchanges against it
                    self._stray = (tx[0], _perf() + self.stray_guard_s)
                    h.timeouts += 1
                else:
                    h.bad_replies += 1
                causes.append(cause)
            h.failures += 1
            h.consecutive_failures += 1
            if len(causes) > 1:
                each = "; ".join(f"{k}) {c}" for k, c in enumerate(causes, 1))
                err = type(err)(f"{err} (attempts: {each})")
            logger.debug("%s", err)
            raise err

    def _classify(self, servo_id, tx, rx, n_reply, what) -> tuple[Exception, str]:
        """The typed error of a failed attempt and its cause in a few words."""
        n_tx = len(tx)
        got = bytes(rx).hex(" ")
        if len(rx) >= n_tx and rx[:n_tx] != tx or 0 < len(rx) < n_tx and rx != tx[:len(rx)]:
            echo = bytes(rx[:n_tx]).hex(" ")
            return ServoEchoError(
                f"servo {servo_id}: {what}: echo {echo} differs from the "
                f"command {tx.hex(' ')} (collision, line noise or a late reply); retry, check "
                f"the cable and that only one host drives the bus"), f"echo {echo} differs"
        if len(rx) == 0:
            return ServoTimeoutError(
                f"servo {servo_id}: {what}: nothing came back, not even the echo of "
                f"{tx.hex(' ')}; check the port, that the adapter is in ICS mode and powered"
            ), "nothing came back"
        if len(rx) <= n_tx:
            return ServoTimeoutError(
                f"servo {servo_id}: {what}: no reply after the echo at {self.baudrate} baud; "
                f"check the servo's ID, power and baud rate (`shunjun servo probe`)"
            ), "no reply after the echo"
        return ServoTimeoutError(
            f"servo {servo_id}: {what}: short reply ({len(rx) - n_tx} of {n_reply} bytes: "
            f"{got}); check power and cabling"), f"short reply ({len(rx) - n_tx} of {n_reply} bytes)"

    # ------------------------------------------------------------- commands
    def set_position(self, servo_id: int, position_ics: int) -> int:
        """Command a position [counts]; returns the measured position [counts].

        Raises JointLimitError (nothing is sent) outside this servo's limits.
        """
        P.check_id(servo_id)
        lo, hi = self._limits.get(servo_id, (P.POSITION_MIN_ICS, P.POSITION_MAX_ICS))
        if not (type(position_ics) is int and lo <= position_ics <= hi):
            raise JointLimitError(
                f"servo {servo_id}: position {position_ics!r} counts is outside its limits "
                f"[{lo}, {hi}]; refused, nothing sent")
        tx = P.encode_position(servo_id, position_ics)
        baud = self.baudrate
        return self.transact(servo_id, tx, 3,
                             lambda r: P.decode_position_reply(servo_id, r, baud), "position")

    def free(self, servo_id: int) -> int:
        """Torque off; returns the measured position [counts]."""
        baud = self.baudrate
        return self.transact(servo_id, P.encode_free(servo_id), 3,
                             lambda r: P.decode_position_reply(servo_id, r, baud), "free")

    def capture_and_hold(self, servo_id: int) -> int:
        """Soft start of one servo: free it, read its position, command that position.

        The captured position is clamped into the servo's limits before it is
        held, so a servo resting just outside them is pulled gently inside.
        Returns the held position [counts].
        """
        with self._lock:
            pos = self.free(servo_id)
            lo, hi = self.limits(servo_id)
            hold = min(max(pos, lo), hi)
            self.set_position(servo_id, hold)
            return hold

    def read_parameter(self, servo_id: int, parameter) -> int:
        """stretch / speed / current / temperature (raw 0..127)."""
        tx = P.encode_read(servo_id, parameter)
        return self.transact(servo_id, tx, 3,
                             lambda r: P.decode_read_reply(servo_id, parameter, r),
                             f"read {parameter}")

    def write_parameter(self, servo_id: int, parameter, value: int) -> None:
        """stretch / speed / current (limit) / temperature (limit), RAM only."""
        tx = P.encode_write(servo_id, parameter, value)
        self.transact(servo_id, tx, 3,
                      lambda r: P.decode_write_reply(servo_id, parameter, value, r),
                      f"write {parameter}={value}")

    def read_position(self, servo_id: int, retries: int = 0) -> int:
        """ICS 3.6 position read (SC 5). An ICS 3.5 servo never answers: ServoTimeoutError."""
        return self.transact(servo_id, P.encode_read_position(servo_id), 4,
                             lambda r: P.decode_read_position_reply(servo_id, r),
                             "read position (ICS 3.6 SC 5)", retries=retries)

    def read_eeprom(self, servo_id: int) -> P.EepromImage:
        return self.transact(servo_id, P.encode_eeprom_read(servo_id), P.REPLY_LEN_EEPROM_READ,
                             lambda r: P.decode_eeprom_read_reply(servo_id, r), "EEPROM read",
                             margin_s=self.eeprom_timeout_s)

    def write_eeprom(self, servo_id: int, image: P.EepromImage, verify: bool = True
                     ) -> P.EepromImage:
        """Write the full image (header checked), then read it back and compare."""
        tx = P.encode_eeprom_write(servo_id, image)
        self.transact(servo_id, tx, P.REPLY_LEN_EEPROM_WRITE,
                      lambda r: P.decode_eeprom_write_reply(servo_id, r), "EEPROM write",
                      margin_s=self.eeprom_timeout_s, retries=0)
        if not verify:
            return image
        back = self.read_eeprom(servo_id)
        if back.nibbles != list(tx[2:]):
            raise ServoProtocolError(
                f"servo {servo_id}: EEPROM read back differs from what was written "
                f"({bytes(back.nibbles).hex()} != {tx[2:].hex()}); restore the backup")
        return back

    def read_id(self) -> int:
        """ID of the single servo on the bus."""
        return self.transact("?", P.encode_id_read(), 1, P.decode_id_reply, "ID read",
                             margin_s=self.eeprom_timeout_s, retries=0)

    def write_id(self, new_id: int, settle_s: float = 0.5) -> int:
        """Renumber the (single!) servo on the bus; waits settle_s afterwards."""
        got = self.transact(new_id, P.encode_id_write(new_id), 1,
                            lambda r: P.decode_id_reply(r, new_id), "ID write",
                            margin_s=self.eeprom_timeout_s, retries=0)
        time.sleep(settle_s)
        return got

    def ping(self, servo_id: int, timeout_s: float | None = None) -> bool:
        """Does servo_id answer a stretch read (harmless)?"""
        try:
            self.transact(servo_id, P.encode_read(servo_id, P.SC_STRETCH), 3,
                          lambda r: P.decode_read_reply(servo_id, P.SC_STRETCH, r), "ping",
                          margin_s=timeout_s, retries=0)
            return True
        except (ServoTimeoutError, ServoProtocolError):
            return False

    def scan(self, ids: Iterable[int] = range(32), timeout_s: float | None = None) -> list[int]:
        """IDs that answer a stretch read."""
        return [i for i in ids if self.ping(i, timeout_s)]


def _same_replies(body: bytes, tx: bytes, n_reply: int) -> bytes | None:
    """The reply when `body` (after the first echo) is only echoes of tx and two or more
    equal replies of n_reply bytes; else None."""
    replies, i = [], 0
    while i < len(body):
        if body[i:i + len(tx)] == tx:
            i += len(tx)
            continue
        replies.append(body[i:i + n_reply])
        i += n_reply
    if len(replies) > 1 and len(replies[0]) == n_reply and replies.count(replies[0]) == len(replies):
        return replies[0]
    return None


def probe_baudrate(port: str, ids: Iterable[int] = range(32), timeout_s: float = 0.01,
                   baudrates: Iterable[int] = (1250000, 625000, 115200)) -> tuple[int, list[int]]:
    """Find the baud rate at which servos answer. Returns (baudrate, ids found).

    Raises ServoTimeoutError naming the rates tried when nothing answers.
    """
    ids = list(ids)
    with IcsBus(port, baudrates[0] if not isinstance(baudrates, range) else 1250000,
                timeout_s=timeout_s, retries=0) as bus:
        for b in baudrates:
            bus.set_baudrate(b)
            found = bus.scan(ids, timeout_s)
            if found:
                return b, found
    raise ServoTimeoutError(f"no servo answered on {port} at {list(baudrates)} baud (IDs "
                            f"{ids[0]}..{ids[-1]}); check power, the adapter's ICS mode switch "
                            f"and the cable")
