"""The emulator on a real pty, driven with bare pyserial: bytes exactly as ics-protocol.md says.

Reads wait for the bytes expected with a generous cap (a busy machine may be slow
to answer); where silence is expected they then wait SILENCE_S for anything more.
"""

import time

import pytest
import serial

from shunjun_drake.ics import protocol as P
from shunjun_drake.ics.emulator import EmulatedServo, IcsEmulator, default_servos

H = bytes.fromhex

#: how long a read waits where the test expects nothing (more) to come [s]
SILENCE_S = 0.1


def _read(port, n: int, timeout=2.0, quiet_s=0.0) -> bytes:
    """Read until n bytes came (or `timeout` [s] passed), then whatever else comes within
    `quiet_s` [s]."""
    # (port opened with timeout=0 and never reconfigured: a pty refuses
    # pyserial's 8E1 settings again at an unchanged speed, section 12)
    rx = b""
    deadline = time.perf_counter() + timeout
    while len(rx) < n and time.perf_counter() < deadline:
        rx += port.read(n - len(rx))
        time.sleep(0.0002)
    end = time.perf_counter() + quiet_s
    while time.perf_counter() < end:
        rx += port.read(256)
        time.sleep(0.0002)
    return rx


def _xfer(port, tx: bytes, n: int, **kw) -> bytes:
    """Write tx on an emptied input buffer; _read what comes back."""
    port.reset_input_buffer()
    port.write(tx)
    return _read(port, n, **kw)


@pytest.fixture
def emu():
    with IcsEmulator(eeprom_write_s=0.02) as e:
        yield e


@pytest.fixture
def port(emu):
    with serial.Serial(emu.port, 115200, parity=serial.PARITY_EVEN, timeout=0) as p:
        yield p


def test_echo_then_position_reply(emu, port):
    emu.servos[2].position_ics = 7998.0
    rx = _xfer(port, H("82 3E 40"), 6)
    assert rx == H("82 3E 40 02 3E 3E")
    assert not emu.servos[2].free and emu.servos[2].target_ics == 8000


def test_free_reply(emu, port):
    emu.servos[2].position_ics = 8123.0
    emu.servos[2].free = False
    assert _xfer(port, H("82 00 00"), 6) == H("82 00 00 02 3F 3B")
    assert emu.servos[2].free


def test_parameter_examples(emu, port):
    assert _xfer(port, H("A4 01"), 5) == H("A4 01 24 01 3C")
    assert _xfer(port, H("A4 02"), 5) == H("A4 02 24 02 7F")
    assert _xfer(port, H("C4 01 50"), 6) == H("C4 01 50 44 01 50")
    assert _xfer(port, H("C4 02 64"), 6) == H("C4 02 64 44 02 64")
    assert _xfer(port, H("A4 01"), 5) == H("A4 01 24 01 50")
    assert (emu.servos[4].stretch, emu.servos[4].speed) == (80, 100)


def test_silences(emu, port):
    # unknown ID: echo only
    assert _xfer(port, H("89 3A 4C"), 3, quiet_s=SILENCE_S) == H("89 3A 4C")
    # ICS 3.5 servo asked for SC 5: echo only
    assert _xfer(port, H("A4 05"), 2, quiet_s=SILENCE_S) == H("A4 05")
    # a current limit outside 1..63 is not a valid write
    assert _xfer(port, H("C4 03 50"), 3, quiet_s=SILENCE_S) == H("C4 03 50")


def test_ics36_position_read():
    servos = default_servos()
    servos[4].ics_version = "3.6"
    with IcsEmulator(servos) as e, serial.Serial(e.port, 115200, parity="E", timeout=0) as p:
        assert _xfer(p, H("A4 05"), 6) == H("A4 05 24 05 3A 4C")


def test_id_commands_single_servo():
    with IcsEmulator([EmulatedServo(id=4)]) as e, serial.Serial(e.port, 115200, parity="E", timeout=0) as p:
        assert _xfer(p, H("FF 00 00 00"), 5) == H("FF 00 00 00 E4")
        assert _xfer(p, H("E7 01 01 01"), 5) == H("E7 01 01 01 E7")
        assert list(e.servos) == [7]
        assert P.EepromImage.from_nibbles(e.servos[7].eeprom).id == 7


def test_eeprom_read_and_write(emu, port):
    rx = _xfer(port, H("A1 00"), 68)
    assert rx[:4] == H("A1 00 21 00") and len(rx) == 68
    img = P.decode_eeprom_read_reply(1, rx[2:])
    assert img.header_ok and img.id == 1 and img.upper_limit_ics == 11500
    img.upper_limit_ics = 9000
    tx = P.encode_eeprom_write(1, img)
    t0 = time.perf_counter()
    rx = _xfer(port, tx, 68)
    assert rx == tx + H("41 00")
    assert time.perf_counter() - t0 >= 0.02  # an EEPROM write takes time
    # the new limit clamps targets
    _xfer(port, P.encode_position(1, 11000), 6)
    assert emu.servos[1].target_ics == 9000


def test_eeprom_write_with_bad_header_ignored(emu, port):
    tx = bytearray(P.encode_eeprom_write(1, P.EepromImage.from_nibbles(emu.servos[1].eeprom)))
    tx[3] = 0xB
    assert _xfer(port, bytes(tx), len(tx), quiet_s=SILENCE_S) == bytes(tx)


def test_0x0d_bytes_pass_unchanged(emu, port):
    pos = 62 * 128 + 13
    emu.servos[1].position_ics = float(pos)
    rx = _xfer(port, P.encode_position(1, pos), 6)
    assert rx == bytes((0x81, 62, 13, 0x01, 62, 13))


def test_motion_is_speed_limited(emu, port, stepped_clock):
    emu.clock = stepped_clock  # the servos move by the time the test steps, not by read times
    s = emu.servos[0]  # KRS-6003RHV: 4.76 rad/s

    def move_for(dt):
        """Counts moved from 7500 toward 11000 in dt [s]."""
        _xfer(port, P.encode_position(0, 11000), 6)
        stepped_clock.t += dt
        rx = _xfer(port, P.encode_position(0, 11000), 6)
        return P.decode_position_reply(0, rx[3:]) - 7500

    _xfer(port, P.encode_position(0, 7500), 6)
    assert move_for(0.1) == pytest.approx(4.76 * P.COUNTS_PER_RAD * 0.1, abs=1)
    # a slower speed parameter slows it proportionally
    _xfer(port, P.encode_write(0, "speed", 32), 6)
    s.position_ics = 7500.0
    assert move_for(0.1) == pytest.approx(4.76 * 32 / 127 * P.COUNTS_PER_RAD * 0.1, abs=1)


@pytest.mark.parametrize("kind", ["no_reply", "wrong_id", "corrupt_byte", "drop_byte", "late",
                                  "reset_free"])
def test_injected_faults_on_the_wire(emu, port, kind):
    emu.servos[3].free = False
    emu.late_s = 5 * SILENCE_S  # a late reply comes well after the read below stops
    emu.inject(kind, servo_id=3)
    good = H("83 3A 4C 03 3A 4C")
    # wait for the bytes this fault leaves, then for anything more
    n = {"no_reply": 3, "reset_free": 3, "late": 3, "drop_byte": 5}.get(kind, 6)
    rx = _xfer(port, H("83 3A 4C"), n, quiet_s=SILENCE_S)
    assert rx != good
    assert emu.faults[kind] == 1
    if kind == "no_reply" or kind == "reset_free" or kind == "late":
        assert rx == H("83 3A 4C")
    if kind == "reset_free":
        assert emu.servos[3].free
    if kind == "wrong_id":
        assert rx[:3] == H("83 3A 4C") and rx[3] != 0x03 and rx[3] & 0xE0 == 0
    if kind == "drop_byte":
        assert len(rx) == 5
    if kind == "late":
        assert _read(port, 3) == good[3:]  # the reply does come, later
    assert _xfer(port, H("83 3A 4C"), 6) == good  # next one is clean


def test_pty_reopen_at_nonstandard_rate(emu):
    for baud in (1250000, 625000, 1250000):
        emu.reset_line()
        with serial.Serial(emu.port, baud, parity="E", timeout=0) as p:
            assert _xfer(p, H("A4 02"), 5) == H("A4 02 24 02 7F")


def test_random_faults_are_seeded():
    # The draws depend on the commands answered, not on when: send one command at a
    # time (the replies are not read), count once the emulator has stopped.
    counts = []
    for _ in range(2):
        with IcsEmulator(fault_rate=0.2, seed=7, late_s=0.001) as e, \
                serial.Serial(e.port, 115200, parity="E", timeout=0) as p:
            for k in range(100):
                p.write(H("A1 01"))
                end = time.monotonic() + 5.0
                while e.commands <= k and time.monotonic() < end:
                    time.sleep(0.0002)
            assert e.commands == 100
        counts.append(dict(e.faults))
    assert counts[0] == counts[1] and 10 <= sum(counts[0].values()) <= 35


def test_motion_waits_for_the_delay_then_accelerates(stepped_clock):
    """A command is acted on delay_s after it came, then the speed grows at the acceleration
    limit up to the speed limit, and the servo brakes so as to stop on the target."""
    servo = EmulatedServo(id=0, max_speed_rad_s=4.0, acceleration_rad_s2=80.0, delay_s=0.015)
    with IcsEmulator([servo], clock=stepped_clock) as e, \
            serial.Serial(e.port, 115200, parity="E", timeout=0) as p:
        def at(t, target=11000):
            stepped_clock.t = t
            rx = _xfer(p, P.encode_position(0, target), 6)
            return (P.decode_position_reply(0, rx[3:]) - 7500) / P.COUNTS_PER_RAD

        assert at(0.0, 7500) == 0.0
        assert at(0.0) == 0.0                  # the command comes at t = 0 ...
        assert at(0.014) == 0.0                # ... and nothing moves for 15 ms
        # 25 ms after acting on it: 0.5 * 80 * 0.025^2 = 0.025 rad (full acceleration)
        assert at(0.040) == pytest.approx(0.025, abs=1e-3)
        # at 4 rad/s after 50 ms of acceleration, 0.1 rad covered by then
        assert at(0.115) == pytest.approx(0.1 + 4.0 * 0.05, abs=1e-3)
        assert abs(servo.velocity_ics_s / P.COUNTS_PER_RAD) == pytest.approx(4.0)
        assert at(2.0) == pytest.approx(3500 / P.COUNTS_PER_RAD, abs=1e-3)   # at rest on it
        assert servo.velocity_ics_s == 0.0
        # freeing it is not delayed: it stops at once where it is (35 ms into the way back)
        at(2.0, 7500)
        stepped_clock.t = 2.05
        _xfer(p, P.encode_free(0), 6)
        back = 0.5 * 80.0 * 0.035 ** 2 * P.COUNTS_PER_RAD
        assert servo.free and servo.position_ics == pytest.approx(11000 - back, abs=0.5)
        stepped_clock.t = 3.0
        _xfer(p, P.encode_free(0), 6)
        assert servo.position_ics == pytest.approx(11000 - back, abs=0.5)
