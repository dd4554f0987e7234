"""Faults and bad input on the servo path, on a real pty with pyserial and the emulator.

The port closed, the adapter unplugged (the pty's other end closed), a second
host, a sustained 50 % fault rate: each ends in the configured safe state at
the update the fault policy names, with health figures that add up. IDs
outside 0..31 are refused before any frame is built. Tests wait on
conditions with generous caps; timing figures live in benchmarks/ics_faults.py.
"""

import json
import math
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
import pytest
import serial
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource

from shunjun_drake.cli import main
from shunjun_drake.errors import ConfigError, ServoPortError, ServoTimeoutError, ServoValueError
from shunjun_drake.ics import protocol as P
from shunjun_drake.ics.bus import IcsBus
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.ics.emulator import EmulatedServo, IcsEmulator, default_eeprom, default_servos
from shunjun_drake.ics.interface import IcsServoInterface
from shunjun_drake.ics.port import lock_holder
from shunjun_drake.robot import nominal

Q0 = np.array([0.5, 0.1, 0.2, 0.0, 0.0])


def _wait(pred, cap_s=5.0):
    """Wait until pred() holds (checked every 5 ms, at most cap_s); return its last value."""
    end = time.monotonic() + cap_s
    while not (v := pred()) and time.monotonic() < end:
        time.sleep(0.005)
    return v


@pytest.fixture
def emu():
    with IcsEmulator(eeprom_write_s=0.01) as e:
        yield e


def _xfer(port, tx: bytes, n: int, cap_s=2.0) -> bytes:
    port.reset_input_buffer()
    port.write(tx)
    rx = b""
    end = time.monotonic() + cap_s
    while len(rx) < n and time.monotonic() < end:
        rx += port.read(n - len(rx))
    return rx


def _one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]


def _health_adds_up(h):
    """Every failed attempt is counted once by its cause."""
    assert h.timeouts + h.bad_replies + h.port_errors == h.retries + h.failures, h


# ---------------------------------------------------------------- IDs 0..31

BAD_IDS = [32, 40, 300, -1, True, 1.0]
_IMG = P.EepromImage.from_nibbles(default_eeprom(1))
ENCODERS = {
    "position": lambda i: P.encode_position(i, 7500),
    "free": P.encode_free,
    "read": lambda i: P.encode_read(i, "speed"),
    "write": lambda i: P.encode_write(i, "speed", 10),
    "read_position": P.encode_read_position,
    "eeprom_read": P.encode_eeprom_read,
    "eeprom_write": lambda i: P.encode_eeprom_write(i, _IMG),
    "id_write": P.encode_id_write,
}


@pytest.mark.parametrize("bad", BAD_IDS)
@pytest.mark.parametrize("encoder", list(ENCODERS))
def test_no_encoder_builds_a_frame_for_an_id_outside_0_31(encoder, bad):
    with pytest.raises(ServoValueError, match=rf"servo ID {bad!r} is outside the ICS range "
                                              rf"0\.\.31"):
        ENCODERS[encoder](bad)


@pytest.mark.parametrize("bad", [40, 300, -1])
def test_the_bus_sends_nothing_for_an_id_outside_0_31(emu, bad):
    with IcsBus(emu.port, timeout_s=0.05) as bus:
        for call in (lambda: bus.set_position(bad, 7500), lambda: bus.free(bad),
                     lambda: bus.read_parameter(bad, "speed"), lambda: bus.ping(bad),
                     lambda: bus.transact(bad, b"\x80", 3, bytes, "raw")):
            with pytest.raises(ServoValueError, match=f"servo ID {bad}"):
                call()
        assert bus.read_parameter(1, "speed") == 127
    assert emu.commands == 1  # only the good read went on the wire


@pytest.mark.parametrize("argv", [["move", "40", "7500"], ["move", "300", "7500"],
                                  ["free", "40"], ["get", "99", "speed"],
                                  ["set", "32", "speed", "10"], ["eeprom", "-1"]])
def test_servo_cli_refuses_ids_in_one_line_before_any_io(emu, capsys, argv):
    bad = argv[1]
    for port in (["--port", emu.port], []):  # with no port either: the ID is checked first
        rc = main(["servo", argv[0], *port, *argv[1:]])
        out, err = capsys.readouterr()
        assert rc == 2 and out == ""  # argparse refuses the ID
        assert f"servo ID {bad} is outside the ICS range 0..31" in _one_line(err)
    assert emu.commands == 0


def test_an_emulated_servo_has_an_ics_id(capsys):
    with pytest.raises(ServoValueError, match="servo ID 40"):
        EmulatedServo(id=40)
    rc = main(["servo", "emulate", "--ids", "1,99", "--duration", "0.01"])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2 and "99" in line and "0..31" in line


# ---------------------------------------------------------------- messages

def test_messages_name_the_parameter_the_clamp_and_each_attempt(capsys):
    servos = default_servos()
    servos[2] = EmulatedServo(id=2, eeprom=default_eeprom(2, lower_ics=4000, upper_ics=11000))
    with IcsEmulator(servos) as e:
        p = ["--port", e.port, "--timeout", "0.05"]
        rc = main(["servo", "set", *p, "2", "current-limit", "64"])
        assert rc == 1
        assert "servo 2: current limit 64 is outside 1..63" in _one_line(capsys.readouterr().err)
        # the servo clamps a target to its EEPROM limits: say what it took
        rc = main(["servo", "move", *p, "2", "11200"])
        out, _ = capsys.readouterr()
        assert rc == 0 and e.servos[2].target_ics == 11000
        assert out == ("servo 2: target 11000 (asked 11200, clamped to its EEPROM limits "
                       "4000..11000), was at 7500 counts\n")
        rc = main(["servo", "move", *p, "2", "8000"])
        assert rc == 0 and capsys.readouterr().out.startswith("servo 2: target 8000, was at")
        # a fault that took every attempt: each attempt's cause is named
        with IcsBus(e.port, timeout_s=0.1, retries=2) as bus:
            for kind in ("no_reply", "wrong_id", "no_reply"):
                e.inject(kind, servo_id=3)
            with pytest.raises(ServoTimeoutError, match=(
                    r"servo 3: position: no reply after the echo.* \(attempts: 1\) no reply "
                    r"after the echo; 2\) bad reply [0-9a-f ]+; 3\) no reply after the echo\)")):
                bus.set_position(3, 7600)
            h = bus.health(3)
            assert (h.transactions, h.retries, h.failures, h.timeouts, h.bad_replies) == \
                (1, 2, 1, 2, 1)
            _health_adds_up(h)


# ---------------------------------------------------------------- the port itself

def test_a_port_error_is_counted_and_loses_the_bus():
    e = IcsEmulator().start()
    bus = IcsBus(e.port, timeout_s=0.05)
    assert bus.set_position(1, 7500) == 7500 and bus.lost is None
    e.stop()  # the adapter is unplugged: the pty's other end is closed
    with pytest.raises(ServoPortError, match="hung up"):
        bus.set_position(1, 7500)
    h = bus.health(1)
    assert (h.transactions, h.failures, h.consecutive_failures, h.port_errors) == (2, 1, 1, 1)
    assert h.retries == 0 and h.timeouts == 0  # a dead port is not retried
    _health_adds_up(h)
    assert isinstance(bus.lost, ServoPortError)
    with pytest.raises(ServoPortError, match="the port is lost"):
        bus.read_parameter(2, "speed")  # at once, without touching the descriptor
    assert bus.health(2).port_errors == 1 and bus.health(2).failures == 1
    bus.close()


def test_a_closed_bus_never_writes_to_a_reused_descriptor(emu):
    bus = IcsBus(emu.port, timeout_s=0.05)
    assert bus.read_parameter(1, "speed") == 127
    bus.close()
    with tempfile.TemporaryFile() as f:  # likely takes the freed descriptor number
        with pytest.raises(ServoPortError, match="closed by this program"):
            bus.set_position(1, 7500)
        f.seek(0)
        assert f.read() == b""
    assert bus.health(1).port_errors == 1


def test_a_second_host_is_refused_and_named(emu, capsys):
    first = IcsBus(emu.port, timeout_s=0.05)
    try:
        with pytest.raises(ServoPortError, match=rf"another program holds {emu.port}: "
                                                 rf"pid {os.getpid()} "):
            IcsBus(emu.port)
        assert lock_holder(emu.port).startswith(f"pid {os.getpid()}")
        rc = main(["run", "--port", emu.port, "--motion", "home", "--hold", "0.1"])
        assert rc == 1
        assert f"another program holds {emu.port}" in _one_line(capsys.readouterr().err)
    finally:
        first.close()
    with IcsBus(emu.port, timeout_s=0.05) as second:  # the lock went with the first
        assert second.read_parameter(1, "speed") == 127


# ---------------------------------------------------------------- the emulator's pty

def test_a_plain_client_reopens_the_emulator_at_any_rate_parity_and_timeout(emu):
    cases = [(115200, "E", 0), (115200, "E", 0), (115200, "E", 0.1), (1250000, "E", 0),
             (1250000, "E", 0), (625000, "N", 0.05), (115200, "E", 1.0), (9600, "O", 0.2),
             (57600, "E", 0.01), (1250000, "E", 0.2)]
    for _ in range(2):
        for baud, parity, timeout in cases:
            with serial.Serial(emu.port, baud, parity=parity, timeout=timeout) as p:
                assert _xfer(p, bytes.fromhex("A4 02"), 5) == bytes.fromhex("A4 02 24 02 7F")
                p.timeout = 0.3  # a new timeout on the open port (pyserial reconfigures)
                assert _xfer(p, bytes.fromhex("A1 01"), 5) == bytes.fromhex("A1 01 21 01 3C")
        for baud in (1250000, 1250000, 625000, 115200, 115200):
            with IcsBus(emu.port, baud, timeout_s=0.05) as bus:
                assert bus.set_position(1, 7500) == 7500
                assert bus.health(1).failures == 0


# ---------------------------------------------------------------- the interface

def _rig(cfg, bus=None):
    b = DiagramBuilder()
    src = b.AddSystem(ConstantVectorSource(Q0))
    ics = b.AddSystem(IcsServoInterface(cfg, nominal(), bus=bus))
    b.Connect(src.get_output_port(), ics.get_input_port(0))
    sim = Simulator(b.Build())
    ctx = ics.GetMyContextFromRoot(sim.get_mutable_context())
    trail = []

    def monitor(_):
        st = ics.GetOutputPort("status").Eval(ctx)
        trail.append(st)
        return (EventStatus.ReachedTermination(None, "safe stop") if st.safe_stop
                else EventStatus.DidNothing())

    sim.set_monitor(monitor)
    sim.Initialize()
    return sim, ics, trail


def _cfg(port, **kw):
    kw.setdefault("timeout_s", 0.05)
    kw.setdefault("soft_start_ramp_s", 0.0)
    return IcsServos(port=port, **kw)


def _advance_until_running(sim, trail, cap_s=5.0):
    """Advance until the interface runs (every servo answered its newest update)."""
    while trail[-1].mode != "running" and sim.get_context().get_time() < cap_s:
        sim.AdvanceTo(sim.get_context().get_time() + 0.01)
    assert trail[-1].mode == "running", trail[-1].last_error


def _run_until_stop(sim, trail, max_t):
    sim.AdvanceTo(max_t)  # the monitor ends the run at the safe stop
    return trail[-1]


def _check_latched_at_once(trail, policy, reason, attempted):
    """Latched at the first update after the fault; `attempted`: did it meet the dead port."""
    st = trail[-1]
    assert st.mode == f"safe_stop_{policy}" and reason in st.last_error
    assert "the servos keep their last one" in st.last_error
    before = next(s for s in reversed(trail[:-1]) if not s.safe_stop)
    assert st.updates == before.updates + 1  # the first update after the fault
    assert st.safe_stop_time_s == st.time_s and math.isfinite(st.safe_stop_latency_s)
    # one attempt met the dead port, or none: a port closed by this program is known closed
    assert sum(h.port_errors for h in st.health) == attempted
    assert sum(h.failures for h in st.health) - sum(h.failures for h in before.health) == \
        attempted
    for h in st.health:
        _health_adds_up(h)


@pytest.mark.parametrize("policy", ["hold", "free"])
def test_port_closed_under_the_interface_latches_the_safe_stop_at_once(emu, policy):
    bus = IcsBus(emu.port, timeout_s=0.05)
    sim, ics, trail = _rig(_cfg(emu.port, safe_stop=policy), bus=bus)
    _advance_until_running(sim, trail)
    t_closed = sim.get_context().get_time()
    bus.close()
    st = _run_until_stop(sim, trail, t_closed + 1.0)
    _check_latched_at_once(trail, policy, "closed by this program", attempted=0)
    assert st.time_s == pytest.approx(t_closed)  # the update right after the close
    assert not any(s.free for s in emu.servos.values())  # nothing could be sent: they hold


@pytest.mark.parametrize("policy", ["hold", "free"])
def test_adapter_unplugged_latches_the_safe_stop_at_once(policy):
    e = IcsEmulator().start()
    try:
        sim, ics, trail = _rig(_cfg(e.port, safe_stop=policy))
        _advance_until_running(sim, trail)
        t_unplugged = sim.get_context().get_time()
        e.stop()  # the pty's other end is closed
        st = _run_until_stop(sim, trail, t_unplugged + 1.0)
        _check_latched_at_once(trail, policy, "hung up", attempted=1)
        assert st.time_s == pytest.approx(t_unplugged)
        # a later update does not touch the lost port: the counters stay as they were
        sim.AdvanceTo(t_unplugged + 1.0)
        assert trail[-1].updates == st.updates + 1 and trail[-1].mode == st.mode
        assert [h.transactions for h in trail[-1].health] == [h.transactions for h in st.health]
        ics.close()
    finally:
        e.stop()


def _check_policy_trip(trail, cfg):
    """The stop latched at the first update where the policy's rule held, not before."""
    allowed = math.floor(cfg.max_miss_fraction * cfg.miss_window_updates + 1e-9)

    def rule(s):
        window = min(s.updates, cfg.miss_window_updates)
        missed = [round(h.recent_miss_fraction * window) for h in s.health]
        return (max(missed) > allowed
                or max(h.consecutive_failures for h in s.health) >= cfg.max_consecutive_failures)

    st = trail[-1]
    assert st.safe_stop and st.mode == f"safe_stop_{cfg.safe_stop}", st.last_error
    assert rule(st), st
    assert not any(rule(s) for s in trail[:-1] if s.updates and not s.safe_stop)
    assert ("consecutive failures" in st.last_error
            or f"failed (more than max_miss_fraction {cfg.max_miss_fraction:g}" in st.last_error)
    for h in st.health:
        _health_adds_up(h)


@pytest.mark.parametrize("policy", ["hold", "free"])
def test_a_sustained_50_percent_fault_rate_trips_the_miss_rate_policy(policy):
    with IcsEmulator(fault_rate=0.5, fault_kinds=("drop_byte",), seed=5) as e:
        cfg = _cfg(e.port, timeout_s=0.01, safe_stop=policy, miss_window_updates=20,
                   max_miss_fraction=0.1)
        sim, ics, trail = _rig(cfg)
        st = _run_until_stop(sim, trail, 10.0)
        ics.close()
        _check_policy_trip(trail, cfg)
        assert st.updates <= 200
        # the bus's figures are the emulator's: every attempt reached it, and every
        # injected fault failed an attempt
        attempts = sum(h.transactions + h.retries for h in st.health)
        assert _wait(lambda: e.commands == attempts), (e.commands, attempts)
        failed = sum(h.retries + h.failures for h in st.health)
        assert failed >= e.faults["drop_byte"] > 0
        if policy == "free":
            assert all(s.free for s in e.servos.values())
        else:
            assert not any(s.free for s in e.servos.values())


def test_a_second_host_that_does_not_lock_trips_the_policy(emu):
    """Another program on the same pty (no lock) sends its own commands and reads replies."""
    stop = threading.Event()
    fd = os.open(emu.port, os.O_RDWR | os.O_NOCTTY)

    def rogue():
        while not stop.is_set():
            os.write(fd, P.encode_position(2, 9000))
            if select.select([fd], [], [], 0.05)[0]:
                os.read(fd, 64)  # takes whatever came, ours or not
    thread = threading.Thread(target=rogue, daemon=True)
    cfg = _cfg(emu.port, timeout_s=0.01, max_consecutive_failures=5, miss_window_updates=20,
               max_miss_fraction=0.25)
    sim, ics, trail = _rig(cfg)
    _advance_until_running(sim, trail)
    thread.start()
    try:
        _run_until_stop(sim, trail, sim.get_context().get_time() + 5.0)
    finally:
        stop.set()
        thread.join(2.0)
        os.close(fd)
        ics.close()
    _check_policy_trip(trail, cfg)


def test_a_loop_that_cannot_keep_its_rate_says_so(caplog):
    with IcsEmulator(reply_delay_s=0.012) as e:  # 5 replies of >= 12 ms: >= 60 ms an update
        sim, ics, trail = _rig(_cfg(e.port, timeout_s=0.2))
        with caplog.at_level("WARNING", logger="shunjun_drake.ics.interface"):
            sim.AdvanceTo(0.2)
        ics.close()
    st = trail[-1]
    assert st.mode == "running" and st.update_duration_s >= 0.05
    warnings = [r.getMessage() for r in caplog.records if "cannot keep its rate" in r.getMessage()]
    assert 1 <= len(warnings) <= 2, warnings  # not at each of the 11 checks
    assert "Hz or less, not 100 Hz" in warnings[0]


def test_new_policy_fields_are_validated():
    for name, value in (("miss_window_updates", 0), ("miss_window_updates", 2.5),
                        ("max_miss_fraction", 0.0), ("max_miss_fraction", math.nan),
                        ("max_miss_fraction", 1.5), ("min_rate_fraction", -0.1),
                        ("max_consecutive_failures", 0)):
        with pytest.raises(ConfigError, match=f"`{name}`"):
            IcsServos(**{name: value}).validate()


# ---------------------------------------------------------------- shunjun run

def _figures(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def test_run_reaches_the_safe_stop_when_the_emulator_is_killed(capsys):
    """The issue's case: the emulator process killed during `run --motion home --hold 8`."""
    proc = subprocess.Popen([sys.executable, "-m", "shunjun_drake.cli", "servo", "emulate",
                             "--duration", "120"], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    port = proc.stdout.readline().strip()

    def kill_once_the_run_holds_the_port():
        if _wait(lambda: lock_holder(port), cap_s=60.0):
            time.sleep(2.0)  # any moment after the open does; after the preroll (1.3 s)
            # the motion has fresh readings to judge
        proc.send_signal(signal.SIGKILL)
    killer = threading.Thread(target=kill_once_the_run_holds_the_port, daemon=True)
    killer.start()
    try:
        rc = main(["run", "--port", port, "--motion", "home", "--hold", "8"])
    finally:
        killer.join(5.0)
        proc.kill()
        proc.wait(5)
    out, err = capsys.readouterr()
    f = _figures(out)
    assert rc == 1 and "the run ended safe_stop_hold" in err
    assert f["mode"] == "safe_stop_hold" and not f["completed"]
    assert f["ended_at_s"] < f["duration_s"] and "hung up" in f["last_error"]
    assert sum(f["port_errors"]) == 1 and sum(f["failures"]) >= 1
    assert f["safe_stop_latency_ms"] is not None and f["safe_stop_latency_ms"] > 0
    # tracking is taken from fresh readings only: none after the stop (a reading is
    # sampled a period after its update), and the dead servo's last one is left out
    if f["readings_until_s"] is not None:
        assert f["readings_until_s"] <= f["safe_stop_time_s"] + 0.01 + 1e-9
        assert f["max_tracking_error_deg"] is not None and f["stale_readings_excluded"] >= 1
    assert f["final_error_deg"] is None


def test_run_under_50_percent_dropped_bytes_warns_and_stops(capsys, caplog):
    with IcsEmulator(fault_rate=0.5, fault_kinds=("drop_byte",), seed=2) as e:
        with caplog.at_level("WARNING"):
            rc = main(["run", "--port", e.port, "--motion", "home", "--hold", "8"])
    f = _figures(capsys.readouterr().out)
    assert rc == 1 and f["mode"] == "safe_stop_hold" and not f["completed"]
    assert "failed (more than max_miss_fraction 0.2 of 50)" in f["last_error"] \
        or "consecutive failures" in f["last_error"]
    assert f["loop_rate_hz"] < 80
    text = caplog.text
    assert "the servo loop cannot keep its rate" in text
    assert "the servo loop ran at" in text and "below its 100 Hz target" in text
    assert sum(f["timeouts"]) + sum(f["bad_replies"]) == sum(f["retries"]) + sum(f["failures"])
