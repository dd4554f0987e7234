"""IcsBus against the pty emulator: transactions, checks, retries, limits, faults, soak."""

import os
import threading
import time

import pytest

from shunjun_drake.errors import (
    JointLimitError,
    ServoEchoError,
    ServoPortError,
    ServoProtocolError,
    ServoTimeoutError,
    ServoValueError,
)
from shunjun_drake.ics import protocol as P
from shunjun_drake.ics.bus import IcsBus, probe_baudrate
from shunjun_drake.ics.emulator import FAULTS, EmulatedServo, IcsEmulator
from shunjun_drake.ics.port import find_adapter_ports

#: reply margin [s]: one a busy machine meets (each expected silence waits it out)
MARGIN_S = 0.05
#: a "late" reply comes this long after the command [s]: well after the bus gave up
LATE_S = 5 * MARGIN_S


@pytest.fixture
def emu():
    with IcsEmulator(eeprom_write_s=0.02, late_s=LATE_S) as e:
        yield e


@pytest.fixture
def bus(emu):
    with IcsBus(emu.port, 1250000, timeout_s=MARGIN_S, retries=1) as b:
        yield b


def test_position_transaction(emu, bus):
    emu.servos[2].position_ics = 7998.0
    t0 = time.perf_counter()
    assert bus.set_position(2, 8000) == 7998
    took = time.perf_counter() - t0
    h = bus.health(2)
    assert (h.transactions, h.retries, h.failures) == (1, 0, 0)
    assert 0 < h.last_latency_s <= took  # (how fast: benchmarks/ics.py)


def test_errors_subclass_builtins():
    assert issubclass(ServoTimeoutError, TimeoutError)
    assert issubclass(ServoEchoError, ServoProtocolError)
    assert issubclass(ServoProtocolError, OSError)
    assert issubclass(ServoPortError, OSError)
    assert issubclass(JointLimitError, ValueError)


def test_limits_refuse_before_sending(emu, bus):
    bus.set_limits(1, 5000, 9000)
    before = emu.commands
    with pytest.raises(JointLimitError, match=r"servo 1: position 9001 .* \[5000, 9000\]"):
        bus.set_position(1, 9001)
    with pytest.raises(JointLimitError, match="servo 1"):
        bus.set_position(1, 7000.5)
    with pytest.raises(JointLimitError, match="servo 3"):
        bus.set_position(3, 11501)  # default: the ICS range
    assert emu.commands == before  # nothing went on the wire
    assert bus.set_position(1, 9000) == 7500


def test_unknown_id_times_out_with_advice(emu):
    # an EEPROM margin far beyond any busy machine's delay: the wait is the position one's
    bus = IcsBus(emu.port, 1250000, timeout_s=MARGIN_S, eeprom_timeout_s=10.0, retries=1)
    t0 = time.perf_counter()
    with bus, pytest.raises(ServoTimeoutError, match="servo 9: position: no reply after the echo"):
        bus.set_position(9, 7500)
    # 2 attempts, each waiting out the position margin (not the EEPROM one)
    assert 2 * MARGIN_S <= time.perf_counter() - t0 < 2 * bus.eeprom_timeout_s
    h = bus.health(9)
    assert (h.transactions, h.retries, h.failures, h.consecutive_failures) == (1, 1, 1, 1)


@pytest.mark.parametrize("kind, error", [("no_reply", None), ("wrong_id", None),
                                         ("corrupt_byte", None), ("drop_byte", None),
                                         ("late", None), ("reset_free", None)])
def test_one_fault_is_retried(emu, bus, kind, error):
    emu.inject(kind, servo_id=3)
    # (the faulted attempt may already have started the servo moving)
    assert 7500 <= bus.set_position(3, 7600) <= 7600
    h = bus.health(3)
    assert (h.transactions, h.retries, h.failures) == (1, 1, 0)
    assert emu.faults[kind] == 1


@pytest.mark.parametrize("kind, error, match", [
    ("no_reply", ServoTimeoutError, "no reply after the echo"),
    ("wrong_id", ServoProtocolError, "bad reply to position"),
    ("reset_free", ServoTimeoutError, "servo 3"),
])
def test_persistent_fault_raises_typed_error(emu, bus, kind, error, match):
    emu.inject(kind, count=2, servo_id=3)
    with pytest.raises(error, match=match):
        bus.set_position(3, 7600)
    assert bus.health(3).failures == 1


def test_echo_mismatch_is_named(emu, bus):
    emu.inject("corrupt_byte", count=2, servo_id=3)
    emu.rng = __import__("numpy").random.default_rng(1)
    try:
        bus.set_position(3, 7600)
    except (ServoEchoError, ServoProtocolError) as e:
        assert "servo 3" in str(e)


def test_parameters_and_capture_and_hold(emu, bus):
    bus.write_parameter(4, "stretch", 80)
    assert bus.read_parameter(4, "stretch") == 80
    assert bus.read_parameter(4, "speed") == 127
    with pytest.raises(ServoValueError, match="current limit 64 is outside 1..63"):
        bus.write_parameter(4, "current", 64)
    s = emu.servos[4]
    s.position_ics, s.free = 8123.0, True
    assert bus.capture_and_hold(4) == 8123
    assert not s.free and s.target_ics == 8123
    # captured outside the limits: held at the nearest limit
    bus.set_limits(0, 5000, 8000)
    emu.servos[0].position_ics = 8500.0
    assert bus.capture_and_hold(0) == 8000
    assert emu.servos[0].target_ics == 8000


def test_ics36_read_position_silent_on_35(emu, bus):
    with pytest.raises(ServoTimeoutError, match="SC 5"):
        bus.read_position(1)
    emu.servos[1].ics_version = "3.6"
    emu.servos[1].position_ics = 7001.0
    assert bus.read_position(1) == 7001


def test_eeprom_write_is_verified(emu, bus):
    img = bus.read_eeprom(2)
    assert img.header_ok and img.id == 2
    img.lower_limit_ics = 4200
    back = bus.write_eeprom(2, img)
    assert back.lower_limit_ics == 4200 and emu.servos[2].lower_ics == 4200
    bad = P.EepromImage.from_nibbles(img.nibbles)
    bad.nibbles[1] = 0xB
    with pytest.raises(ServoValueError, match="0x5A"):
        bus.write_eeprom(2, bad)


def test_id_read_and_write_single_servo():
    with IcsEmulator([EmulatedServo(id=4)]) as e, IcsBus(e.port, 115200, timeout_s=MARGIN_S) as b:
        assert b.read_id() == 4
        assert b.write_id(9, settle_s=0.0) == 9
        assert b.scan(range(12)) == [9]


def test_scan_and_probe(emu):
    assert probe_baudrate(emu.port, ids=range(8), timeout_s=MARGIN_S) == (1250000, [0, 1, 2, 3, 4])


def test_reopen_and_baud_switch_on_pty(emu):
    for baud in (1250000, 1250000, 625000, 115200, 115200):
        with IcsBus(emu.port, baud, timeout_s=MARGIN_S) as b:
            assert b.set_position(1, 7500) == 7500
            b.set_baudrate(625000)
            b.set_baudrate(1250000)
            assert b.read_parameter(1, "speed") == 127


def test_port_errors_are_clear(tmp_path):
    with pytest.raises(ServoPortError, match="--port"):
        IcsBus(str(tmp_path / "ttyUSB9"))
    dev = tmp_path / "locked"
    dev.write_text("")
    os.chmod(dev, 0)
    if os.geteuid() != 0:
        with pytest.raises(ServoPortError, match="dialout"):
            IcsBus(str(dev))
    with pytest.raises(ServoValueError, match="probe"):
        IcsBus("loop://", 9600)


def test_permission_error_names_dialout_and_port():
    import errno

    import serial

    from shunjun_drake.ics.port import port_error
    e = serial.SerialException(errno.EACCES, "could not open port /dev/ttyUSB0: [Errno 13] "
                                             "Permission denied: '/dev/ttyUSB0'")
    msg = str(port_error("/dev/ttyUSB0", e))
    assert "dialout" in msg and "--port" in msg and "/dev/ttyUSB0" in msg


def test_any_pyserial_url_loop():
    # loop:// has no file descriptor: the pyserial read path. The echo comes
    # back, no servo answers.
    with IcsBus("loop://", 115200, timeout_s=MARGIN_S) as b:
        with pytest.raises(ServoTimeoutError, match="servo 2: position: no reply after the echo"):
            b.set_position(2, 7500)
        assert b.health(2).retries == 1


def test_wire_time_is_modelled_on_request():
    with IcsEmulator(wire_baudrate=115200) as e, \
            IcsBus(e.port, 115200, timeout_s=MARGIN_S) as b:
        t0 = time.perf_counter()
        for _ in range(20):
            b.set_position(1, 7500)
        per = (time.perf_counter() - t0) / 20
        assert per >= P.wire_time_s(6, 115200)  # 573 us per position transaction
        assert b.health(1).failures == 0


def test_closed_emulator_is_a_port_error():
    e = IcsEmulator().start()
    b = IcsBus(e.port, 1250000, timeout_s=MARGIN_S)
    e.stop()
    with pytest.raises((ServoPortError, ServoTimeoutError)):
        b.set_position(1, 7500)
    b.close()


def test_adapter_discovery_returns_list():
    assert isinstance(find_adapter_ports(), list)  # none attached here


def test_thread_safety(emu, bus):
    errors = []

    def worker(sid):
        try:
            for _ in range(200):
                assert bus.set_position(sid, 7500) == 7500
        except Exception as e:  # noqa: BLE001 - report anything
            errors.append(e)
    threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert sum(bus.health(i).transactions for i in range(4)) == 800
    assert sum(bus.health(i).failures for i in range(4)) == 0


def test_a_late_reply_is_rejected_by_a_later_transaction(emu, bus):
    """A reply that comes after the bus gave up lands in a later transaction, whose checks
    reject it instead of taking it for that servo's answer."""
    emu.late_s = 0.3
    emu.inject("late", servo_id=3)
    assert 7500 <= bus.set_position(3, 7600) <= 7600  # the first attempt is given up
    # servo 9 is absent: its echo comes, then (within this margin) servo 3's late reply
    with pytest.raises(ServoProtocolError, match="servo 9: bad reply to position: '03 "):
        bus.transact(9, P.encode_position(9, 7500), 3,
                     lambda r: P.decode_position_reply(9, r, bus.baudrate), "position",
                     margin_s=2.0, retries=0)
    assert bus.set_position(3, 7600) == 7600  # and the line is clean again


def test_a_late_reply_to_the_same_command_is_not_taken_for_the_next_answer():
    """Servo 2's reply comes after the bus gave up on it and before the answer to the next
    command to servo 2 (the servos here answer after a turnaround): byte for byte it is an
    answer, so the bus listens to the end of the margin, sees one reply too many and asks
    again, instead of reporting the position the servo had before it was moved."""
    with IcsEmulator(reply_delay_s=0.2, late_s=0.1) as e, \
            IcsBus(e.port, 1250000, timeout_s=0.25, retries=0) as b:
        e.inject("late", servo_id=2)
        with pytest.raises(ServoTimeoutError):
            b.free(2)  # its reply (7500) comes at 0.3 s, the bus gave up at 0.25 s
        e.move_by_hand(2, 9000)
        b.retries = 1
        assert b.free(2) == 9000  # not the late 7500 that came first
        h = b.health(2)
        assert (h.timeouts, h.bad_replies, h.retries, h.failures) == (1, 1, 1, 1)
        # the same again, but the servo has not moved: both replies say 9000, so that is
        # the answer, whichever of the two is its own
        e.inject("late", servo_id=2)
        b.retries = 0
        with pytest.raises(ServoTimeoutError):
            b.free(2)
        assert b.free(2) == 9000 and b.health(2).failures == 2   # the timeout only


def test_a_late_reply_completing_a_short_one_is_rejected(emu, bus):
    """A reply short of a byte, completed by another servo's late reply in the same margin,
    is not decoded from the mix: the bytes beyond echo + reply give it away."""
    emu.late_s = 2 * MARGIN_S
    emu.inject("late", servo_id=2)
    bus.retries = 0
    with pytest.raises(ServoTimeoutError):
        bus.set_position(2, 7500)
    emu.inject("no_reply", servo_id=4)  # servo 4 stays silent; servo 2's reply comes in
    with pytest.raises(ServoProtocolError, match="more than echo \\+ reply"):
        bus.transact(4, P.encode_position(4, 7500), 2, lambda r: r, "position",
                     margin_s=4 * MARGIN_S)


def test_a_retry_answered_at_once_is_kept_while_the_late_reply_is_still_due(emu, bus):
    """The retry of a command whose reply is late gets its own reply with the echo: it is
    taken (the late one comes after it, and is drained before the next command)."""
    emu.late_s = 1.5 * MARGIN_S        # after the first attempt's margin, within the guard
    emu.inject("late", servo_id=3)
    assert 7500 <= bus.set_position(3, 7600) <= 7600
    h = bus.health(3)
    assert (h.timeouts, h.bad_replies, h.failures) == (1, 0, 0)
    time.sleep(MARGIN_S)                # the late reply has come by now
    assert bus.set_position(3, 7600) <= 7600 and bus.health(3).failures == 0


def _soak(n, seed, late_s):
    limits = (5000, 10000)
    with IcsEmulator(fault_rate=0.01, seed=seed, late_s=late_s) as e, \
            IcsBus(e.port, 1250000, timeout_s=MARGIN_S, retries=2) as b:
        for sid in e.servos:
            b.set_limits(sid, *limits)
        rng = __import__("numpy").random.default_rng(seed)
        targets = rng.integers(4500, 10500, size=n)  # 1/6 outside the limits
        refused = sent_outside = failed = 0
        for k in range(n):
            sid = k % 5
            t = int(targets[k])
            try:
                b.set_position(sid, t)
                if not limits[0] <= t <= limits[1]:
                    sent_outside += 1
            except JointLimitError:
                refused += 1
            except (ServoTimeoutError, ServoProtocolError):
                failed += 1
        time.sleep(0.01)
        # every command the emulator saw was inside the limits
        outside = [s.target_ics for s in e.servos.values()
                   if not limits[0] <= s.target_ics <= limits[1] and not s.free]
        detected = sum(b.health(i).retries + b.health(i).failures for i in range(5))
        injected = sum(e.faults.values())
        return dict(refused=refused, sent_outside=sent_outside, failed=failed,
                    detected=detected, injected=injected, late=e.faults["late"],
                    outside=outside, kinds=set(e.faults), expected_refused=int(
                        ((targets < limits[0]) | (targets > limits[1])).sum()))


def _check_soak(r, n):
    assert r["sent_outside"] == 0 and r["outside"] == []
    assert r["refused"] == r["expected_refused"]
    assert r["injected"] >= 0.004 * (n - r["refused"])
    # every injected fault was seen by the bus; a late reply that lands in a later
    # attempt can spoil one more or coincide with another fault
    assert r["injected"] - r["late"] <= r["detected"] <= r["injected"] + 3 * r["late"]
    assert r["detected"] >= 0.9 * r["injected"]
    assert r["failed"] <= r["injected"] // 20 + 2


def test_soak_short():
    # Late replies come after the run: in a short soak most of the time is spent waiting
    # out faults' margins, and one landing in such a wait can pass for the missing
    # reply, which would make the count a matter of timing (the landing itself:
    # test_a_late_reply_is_rejected_by_a_later_transaction; the long soak lets them land).
    n = 2000
    r = _soak(n, seed=3, late_s=60.0)
    _check_soak(r, n)


@pytest.mark.slow
def test_soak_100k():
    n = 100_000
    r = _soak(n, seed=11, late_s=2 * MARGIN_S)
    _check_soak(r, n)
    assert r["kinds"] == set(FAULTS)
