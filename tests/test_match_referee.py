"""The RefereeSystem alone, and the operator's keyboard through a real pty."""

import dataclasses
import os
import pty
import select
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from shunjun_drake.camera.config import NoCamera
from shunjun_drake.errors import ConfigError
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.ics.emulator import IcsEmulator
from shunjun_drake.ics.interface import IcsServoInterface
from shunjun_drake.match.clock import ClockRules
from shunjun_drake.match.commands import (
    MeshcatButtons,
    QueueSource,
    RefereeScript,
    ScriptEvent,
    ScriptSource,
    load_referee_script,
)
from shunjun_drake.match.figures import halt_figures
from shunjun_drake.match.halt import move_along, stop_along, straight_path
from shunjun_drake.match.keyboard import KEYS
from shunjun_drake.match.referee import RefereeSystem
from shunjun_drake.match.status import CommandRecord, HaltRecord
from shunjun_drake.planning.spline import HermiteSpline
from shunjun_drake.planning.system import PlannerStatus
from shunjun_drake.robot import CHUDAN_RAD, RobotParams
from shunjun_drake.servo_status import ServoStatus
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.scenario import load_scenario

ROBOT = RobotParams()
V, A = np.asarray(ROBOT.velocity_limit_rad_s), np.asarray(ROBOT.acceleration_limit_rad_s2)


class Rig:
    """A RefereeSystem with the planner idle at chudan and the servos' status fixed."""

    def __init__(self, model=None, clock_rules=None):
        self.queue = QueueSource("test")
        self.ref = RefereeSystem(ROBOT, CHUDAN_RAD, sources=[self.queue], model=model,
                                 clock_rules=clock_rules)
        self.sim = Simulator(self.ref)
        self.ctx = self.sim.get_mutable_context()
        self.ref.GetInputPort("position").FixValue(self.ctx, np.array(CHUDAN_RAD))
        self.ref.GetInputPort("plan_figures").FixValue(self.ctx, PlannerStatus())
        self.ref.GetInputPort("busy").FixValue(self.ctx, [0.0])
        self.servo(ServoStatus())
        self.sim.Initialize()

    def plan(self, trajectory, technique="men"):
        """The planner runs `trajectory` (servo angles) from now, for a `technique`."""
        plan = SimpleNamespace(trajectory=trajectory, duration_s=trajectory.end_time(),
                               contact_time_s=trajectory.end_time(),
                               request=SimpleNamespace(technique=technique))
        start = self.ctx.get_time()
        self.ref.GetInputPort("plan_figures").FixValue(self.ctx, PlannerStatus(
            request_id=1, ok=True, plan=plan, start_time_s=start))
        self.ref.GetInputPort("busy").FixValue(self.ctx, [1.0])
        self.planner_q = lambda: trajectory.value(self.ctx.get_time() - start).ravel()
        return start

    def servo(self, status):
        self.ref.GetInputPort("servo_status").FixValue(self.ctx, status)

    def press(self, *commands, wait_s=0.02):
        for c in commands:
            self.queue.push(c)
            self.sim.AdvanceTo(self.ctx.get_time() + wait_s)
        return self.status

    @property
    def status(self):
        return self.ref.GetOutputPort("referee").Eval(self.ctx)

    def out(self, port):
        return self.ref.GetOutputPort(port).Eval(self.ctx)[0]


def test_hajime_mate_hajime_yame():
    rig = Rig()
    assert rig.status.mode == "waiting" and rig.out("enable") == 0
    assert rig.press("hajime").mode == "fighting" and rig.out("enable") == 1
    s = rig.press("mate", "mate")
    assert s.mode == "halted" and rig.out("enable") == 0
    assert s.commands[-1].note == "already halted" and len(s.halts) == 1
    assert rig.press("hajime").mode == "fighting"
    s = rig.press("yame")
    assert s.mode == "ended" and rig.out("free") == 1 and s.clock.ended
    assert not rig.press("hajime").commands[-1].accepted


def test_an_unknown_command_is_ignored_and_kept():
    rig = Rig()
    s = rig.press("hajime", "kick")
    assert s.mode == "fighting"
    assert not s.commands[-1].accepted and "unknown" in s.commands[-1].note


def test_hajime_while_halted_by_a_fault_is_refused_until_cleared():
    rig = Rig()
    rig.press("hajime")
    rig.servo(ServoStatus(mode="safe_stop_hold", last_error="servo 2 silent"))
    s = rig.press("hajime")
    assert s.mode == "fault" and "servo 2 silent" in s.fault
    assert not s.commands[-1].accepted and "clear" in s.commands[-1].note
    s = rig.press("clear")                       # the servos still report the safe stop
    assert not s.commands[-1].accepted and s.mode == "fault"
    rig.servo(ServoStatus())
    assert rig.press("clear").mode == "halted"
    assert rig.press("hajime").mode == "fighting"


def test_estop_and_mate_free_free_at_once_and_relax_after_the_stop():
    for command in ("estop", "mate_free"):
        rig = Rig()
        rig.press("hajime")
        s = rig.press(command, wait_s=0.006)
        assert s.mode == "free" and rig.out("free") == 1 and not s.clock.running
        assert s.halts[-1].free_s - s.commands[-1].time_s <= 0.005 + 1e-9
    rig = Rig()
    rig.press("hajime")
    rig.plan(braking_swing())
    rig.sim.AdvanceTo(rig.ctx.get_time() + 0.1)
    s = rig.press("relax", wait_s=0.006)
    assert s.mode == "stopping" and rig.out("free") == 0          # the brake first
    rig.sim.AdvanceTo(rig.ctx.get_time() + s.halts[-1].brake_s + 0.01)
    assert rig.status.mode == "free" and rig.out("free") == 1


def test_the_operators_decisions_score():
    rig = Rig()
    rig.press("hajime", "point_us", "foul_them", "foul_them")
    s = rig.status
    assert s.clock.points == {"us": 2, "them": 0} and s.clock.ended
    s = rig.press("timeout_us")
    assert s.commands[-1].command == "timeout_us"


def test_the_decision_ends_the_match_as_yame_does_back_in_chudan_then_free():
    """The second point (best of three) in the middle of a swing: the match ends as 止め
    does -- the swing stopped, back to chudan, then free; the selector disabled, no
    はじめ after it -- and the status and the record say what ended it."""
    rig = Rig()
    rig.press("hajime", "point_us")
    assert rig.status.mode == "fighting" and not rig.status.clock.ended
    start = rig.plan(braking_swing())
    rig.sim.AdvanceTo(start + 0.1)
    s = rig.press("point_us", wait_s=0.006)
    assert s.clock.ended and s.clock.winner == "us" and s.ended_by == "us reached 2 points"
    point, end = s.commands[-2:]
    assert point.command == "point_us" and point.accepted
    assert (end.command, end.source, end.accepted) == ("yame", "decision", True)
    assert "ends as 止め" in end.note
    assert s.mode == "stopping" and s.then == "home" and s.halts[-1].during_move
    assert rig.out("enable") == 0 and rig.out("free") == 0       # the brake first
    rig.ref.GetInputPort("busy").FixValue(rig.ctx, [0.0])
    rig.sim.AdvanceTo(rig.ctx.get_time() + 3.0)
    s = rig.status
    assert s.mode == "ended" and rig.out("free") == 1 and rig.out("enable") == 0
    np.testing.assert_allclose(rig.ref.GetOutputPort("position").Eval(rig.ctx), CHUDAN_RAD,
                               atol=1e-9)
    assert not rig.press("hajime").commands[-1].accepted


def test_time_up_ends_the_match_as_yame_does():
    rig = Rig(clock_rules=ClockRules(duration_s=1.0))
    rig.press("hajime", "mate", "hajime")          # the clock stops while halted
    rig.sim.AdvanceTo(0.9)
    assert rig.status.mode == "fighting"
    rig.sim.AdvanceTo(1.2)
    s = rig.status
    assert s.mode == "ended" and rig.out("free") == 1 and s.ended_by == "time up, level"
    assert (s.commands[-1].command, s.commands[-1].source) == ("yame", "decision")
    assert s.clock.elapsed_s(1.2) == pytest.approx(1.0)


# --- stops along a path -----------------------------------------------------------------------
def swing():
    """A joint-space swing at the velocity limits of its slowest joint (a plan's worst case)."""
    q0, q1 = np.array(CHUDAN_RAD), np.array(CHUDAN_RAD) + [0.9, 0.5, -0.8, 0.4, 0.6]
    return straight_path(q0, q1, V)


def test_a_stop_along_the_path_keeps_every_limit_and_the_path():
    path = swing()
    tau0 = 0.4 * path.end_time()
    move = stop_along(path, tau0, V, A)
    u = np.linspace(0, move.duration_s, 400)
    q, qd, qdd = move.joint_motion(u)
    assert (np.abs(qd) <= V * (1 + 1e-6)).all() and (np.abs(qdd) <= A * 1.01).all()
    assert np.abs(qd[-1]).max() < 1e-9 and move.duration_s < 0.5
    # on the path: each q is the path's q at some τ
    taus = move.tau(u)
    np.testing.assert_allclose(q, path.eval(taus), atol=1e-12)
    assert np.all(np.diff(taus) >= -1e-12)
    back = move_along(path, move.tau_end, 0.0, V, A)
    np.testing.assert_allclose(back.q(back.duration_s), CHUDAN_RAD, atol=1e-9)



def braking_swing():
    """A time-optimal 1-joint-led swing: the shoulder accelerates at its limit to 90 % of
    its top speed, then brakes at its limit to rest (the others follow at a third)."""
    a = A[0]
    T = 0.9 * V[0] / a
    t = np.linspace(0.0, 2 * T, 41)
    s = np.where(t < T, 0.5 * a * t * t, a * T * T - 0.5 * a * (2 * T - t) ** 2)
    sd = np.where(t < T, a * t, a * (2 * T - t))
    w = np.array([1.0, 1 / 3, -1 / 3, 1 / 3, 1 / 3])
    return HermiteSpline(t, np.array(CHUDAN_RAD) + s[:, None] * w, sd[:, None] * w)


def test_a_stop_while_the_plan_brakes_at_a_limit_coasts_then_stops_within_the_limits():
    """While a joint already brakes at its limit no ramp from now fits: the stop used to
    fall back to a 12 s ramp (the plan played on, the 待て ignored)."""
    path = braking_swing()
    tau0 = 0.7 * path.end_time()           # braking, before the plan's own rest
    move = stop_along(path, tau0, V, A)
    assert move.duration_s <= path.end_time() - tau0 + 1e-9 and move.cruise_s > 0.0
    u = np.linspace(0, move.duration_s, 400)
    q, qd, qdd = move.joint_motion(u)
    assert (np.abs(qd) <= V * (1 + 1e-6)).all() and (np.abs(qdd) <= A * 1.01).all()
    assert np.abs(qd[-1]).max() < 1e-9 and move.tau_end <= path.end_time() + 1e-12
    # where nothing brakes at a limit the stop ramps at once
    assert stop_along(path, 0.2 * path.end_time(), V, A).cruise_s == 0.0

# --- the referee script ----------------------------------------------------------------------
def test_a_referee_script_is_loaded_and_checked(tmp_path):
    f = tmp_path / "ref.yaml"
    f.write_text("events:\n  - {time_s: 0.5, command: hajime}\n  - {time_s: 2.0, command: mate}\n")
    script = load_referee_script(f)
    assert [e.command for e in script.events] == ["hajime", "mate"]
    f.write_text("events:\n  - {time_s: 0.5, command: dance}\n")
    with pytest.raises(ConfigError, match="command"):
        load_referee_script(f)
    f.write_text("events:\n  - {time_s: 2.0, command: hajime}\n  - {time_s: 1.0, command: mate}\n")
    with pytest.raises(ConfigError, match="time order"):
        load_referee_script(f)
    with pytest.raises(ConfigError):
        RefereeScript([ScriptEvent(time_s=-1.0)]).validate()


# --- the keyboard, through a real terminal ---------------------------------------------------
CHILD = r"""
import sys, time
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource
from shunjun_drake.match.commands import QueueSource
from shunjun_drake.match.keyboard import KeyboardOperator, bus_health, status_line
from shunjun_drake.match.referee import RefereeSystem
from shunjun_drake.planning.spline import HermiteSpline
from shunjun_drake.planning.system import PlannerStatus
from shunjun_drake.robot import CHUDAN_RAD, RobotParams
from shunjun_drake.servo_status import ServoStatus
q = QueueSource()
ref = RefereeSystem(RobotParams(), CHUDAN_RAD, sources=[q])
sim = Simulator(ref); ctx = sim.get_mutable_context()
ref.GetInputPort("position").FixValue(ctx, np.array(CHUDAN_RAD))
ref.GetInputPort("plan_figures").FixValue(ctx, PlannerStatus())
ref.GetInputPort("busy").FixValue(ctx, [0.0])
ref.GetInputPort("servo_status").FixValue(ctx, ServoStatus())
sim.Initialize()
op = KeyboardOperator(q, free_after_s=0.2)
seen = 0
while True:
    sim.AdvanceTo(ctx.get_time() + 0.01)
    s = ref.GetOutputPort("referee").Eval(ctx)
    for c in s.commands[seen:]:
        op.write(f"DID {c.command} {'ok' if c.accepted else 'refused'} -> {s.mode}\r\n")
    seen = len(s.commands)
    op.show_status(status_line(s, ctx.get_time(), detection="men",
                               bus=bus_health(ServoStatus(mode="running"))))
    if any(c.command == "quit" for c in s.commands):
        break
    time.sleep(0.005)
op.close()
"""


def read_until(fd, text, timeout_s=20.0):
    buf = b""
    end = time.monotonic() + timeout_s
    while text.encode() not in buf:
        r, _, _ = select.select([fd], [], [], max(0.0, end - time.monotonic()))
        if not r:
            raise AssertionError(f"{text!r} not on screen; got {buf.decode(errors='replace')[-600:]}")
        try:
            buf += os.read(fd, 4096)
        except OSError:
            break
    return buf.decode(errors="replace")


def test_each_key_does_what_the_screen_says():
    pid, fd = pty.fork()
    if pid == 0:  # the child: the operator's program on a real terminal
        os.execvpe(sys.executable, [sys.executable, "-c", CHILD],
                   dict(os.environ, PYTHONPATH=os.getcwd()))
    try:
        screen = read_until(fd, "Ctrl-C")
        table = {}
        for line in screen.splitlines():
            parts = line.split()
            if len(parts) >= 2 and parts[1] in KEYS.values():
                table[" " if parts[0] == "space" else parts[0]] = parts[1]
        assert table == KEYS
        expect = {" ": "-> halted", "1": "-> fighting", "r": "-> free"}
        for key in ("h", " ", " ", "x", "h", "1", "r"):
            os.write(fd, key.encode())
            if key == "x":
                assert "unknown key: ignored" in read_until(fd, "key x:")
                continue
            if key == "h":   # はじめ after a 待て resumes (back to chudan) before fighting,
                # and the child prints the mode of the tick it saw the command in
                shown = read_until(fd, f"DID {KEYS[key]} ok -> ")
                shown += read_until(fd, "mode fighting")
            else:
                shown = read_until(fd, f"DID {KEYS[key]} ok {expect[key]}")
            assert f"key {'space' if key == ' ' else key}: {KEYS[key]}: " in shown
        line = read_until(fd, "mode free (free)")          # the status line
        assert "1-0" in line and "seen men" in line and "bus running 0 failed" in line
        os.write(fd, b"\x03")                          # Ctrl-C: 待て, then free, then quit
        screen = read_until(fd, "DID quit")
        assert "safe stop" in screen and "DID estop" in screen
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:           # the child quits by itself
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if select.select([fd], [], [], 0.05)[0]:
                _drain(fd)
        else:
            raise AssertionError("the operator's program did not quit")
    finally:
        os.close(fd)
    assert os.waitstatus_to_exitcode(status) == 0


def _drain(fd):
    try:
        os.read(fd, 4096)
    except OSError:
        pass


# --- free on request: the ICS free command through the servo interface ----------------------
class _Probe(LeafSystem):
    """Records, at one event at `at_s` (an unrestricted update, as a camera frame's render
    is), whether every emulated servo is free."""

    def __init__(self, emu, at_s: float):
        super().__init__()
        self.seen: list[tuple[float, bool]] = []
        self._emu = emu
        self.DeclarePeriodicUnrestrictedUpdateEvent(100.0, at_s, self._look)

    def _look(self, context, state):
        self.seen.append((context.get_time(), all(s.free for s in self._emu.servos.values())))
        return EventStatus.DidNothing()


def wire_referee_to_servos(b, ref, ics):
    """The referee's position, free and halt into the servo interface `ics`; its status and
    measured positions back into the referee."""
    b.Connect(ref.GetOutputPort("position"), ics.GetInputPort("position"))
    b.Connect(ref.GetOutputPort("free"), ics.GetInputPort("free"))
    b.Connect(ref.GetOutputPort("halt"), ics.GetInputPort("halt"))
    b.Connect(ics.GetOutputPort("status"), ref.GetInputPort("servo_status"))
    b.Connect(ics.GetOutputPort("position_measured"), ref.GetInputPort("position_measured"))


def _referee_on_the_bus(emu, clock, sources, probe=None):
    """RefereeSystem (holding chudan) -> IcsServoInterface on the emulator's bus; `probe`
    a system added after them."""
    b = DiagramBuilder()
    ref = b.AddSystem(RefereeSystem(ROBOT, CHUDAN_RAD, sources=sources))
    home = b.AddSystem(ConstantVectorSource(np.array(CHUDAN_RAD)))
    idle = b.AddSystem(ConstantVectorSource([0.0]))
    plan = b.AddSystem(ConstantValueSource(AbstractValue.Make(PlannerStatus())))
    ics = b.AddSystem(IcsServoInterface(IcsServos(port=emu.port, timeout_s=0.05,
                                                  soft_start_ramp_s=0.0), ROBOT))
    b.Connect(home.get_output_port(), ref.GetInputPort("position"))
    b.Connect(idle.get_output_port(), ref.GetInputPort("busy"))
    b.Connect(plan.get_output_port(), ref.GetInputPort("plan_figures"))
    wire_referee_to_servos(b, ref, ics)
    if probe is not None:
        b.AddSystem(probe)
    sim = Simulator(b.Build())
    clock.follow(sim)
    return sim, ref, ics


def test_the_referees_free_frees_every_servo_on_the_bus_and_recaptures_after(stepped_clock):
    """RefereeSystem.free -> IcsServoInterface.free: the servos go limp (the emulator sees
    the free commands) within one servo period, and hold again after はじめ."""
    with IcsEmulator(clock=stepped_clock) as emu:
        queue = QueueSource("test")
        sim, ref, ics = _referee_on_the_bus(emu, stepped_clock, [queue])
        ctx = sim.get_mutable_context()
        sim.AdvanceTo(0.05)
        queue.push("hajime")
        sim.AdvanceTo(0.1)
        assert not any(s.free for s in emu.servos.values())
        queue.push("mate_free")
        t_free = 0.1
        sim.AdvanceTo(t_free + 0.02)
        status = ics.GetOutputPort("status").Eval(ics.GetMyContextFromRoot(ctx))
        assert status.mode == "free" and all(s.free for s in emu.servos.values())
        # the servos moved by hand while limp; はじめ goes back to chudan from there
        emu.move_by_hand(0, emu.servos[0].position_ics + 300)
        queue.push("hajime")
        sim.AdvanceTo(1.5)
        status = ics.GetOutputPort("status").Eval(ics.GetMyContextFromRoot(ctx))
        assert status.mode == "running" and not any(s.free for s in emu.servos.values())
        q = ics.GetOutputPort("position_measured").Eval(ics.GetMyContextFromRoot(ctx))
        np.testing.assert_allclose(q, CHUDAN_RAD, atol=0.01)
        r = ref.GetOutputPort("referee").Eval(ref.GetMyContextFromRoot(ctx))
        assert r.mode == "fighting"
        assert r.halts[-1].free_s - t_free <= ref.period_s + 1e-9


def test_the_referees_free_is_on_the_bus_before_the_next_event_runs(stepped_clock):
    """待て free at a referee tick that is not a servo update's (0.105 s: the updates are at
    0.10 and 0.11): the free commands go out at the end of the referee's own step, so an
    event just after it (here at +0.1 ms; on HIL the camera's render, whose 10 Hz ticks
    fall 1 ulp after the 5 ms grid's at times like 130.2 s, and take tens of ms) finds
    every servo free already -- it does not sit between the 待て and the free. (Before,
    the free waited for the next servo update, after that event: the probe saw the
    servos still driven.)"""
    t_free = 0.105
    with IcsEmulator(clock=stepped_clock) as emu:
        probe = _Probe(emu, t_free + 1e-4)
        script = ScriptSource(RefereeScript([ScriptEvent(0.05, "hajime"),
                                             ScriptEvent(t_free, "mate_free")]))
        sim, ref, ics = _referee_on_the_bus(emu, stepped_clock, [script], probe)
        ctx = sim.get_mutable_context()
        sim.AdvanceTo(t_free - 0.001)
        assert not any(s.free for s in emu.servos.values())
        sim.AdvanceTo(t_free + 0.02)
        assert probe.seen == [(pytest.approx(t_free + 1e-4), True)]
        r = ref.GetOutputPort("referee").Eval(ref.GetMyContextFromRoot(ctx))
        assert r.mode == "free" and r.halts[-1].free_s == pytest.approx(t_free)
        status = ics.GetOutputPort("status").Eval(ics.GetMyContextFromRoot(ctx))
        assert status.mode == "free" and status.last_error == ""
        assert all(s.free for s in emu.servos.values())


def test_a_debug_strike_is_asked_only_of_a_halted_arm_in_chudan():
    rig = Rig()
    s = rig.press("debug_men")
    assert s.mode == "debug" and s.debug.technique == "men" and s.debug.request_id == 1
    assert rig.ref.GetOutputPort("debug").Eval(rig.ctx).request_id == 1
    s = rig.press("hajime")
    assert not s.commands[-1].accepted and "debug" in s.commands[-1].note
    rig.sim.AdvanceTo(rig.ctx.get_time() + 1.1)         # never started (no planner): back
    assert rig.status.mode == "waiting"
    rig.press("hajime")
    s = rig.press("debug_kote")
    assert not s.commands[-1].accepted and s.mode == "fighting"


def _msgpack_button(name: str) -> bytes:
    """Meshcat's websocket message for a click on button `name` (msgpack, by hand)."""
    def text(s):
        b = s.encode()
        return (bytes([0xA0 | len(b)]) if len(b) < 32 else bytes([0xD9, len(b)])) + b
    return bytes([0x82]) + text("type") + text("button") + text("name") + text(name)


def test_meshcat_buttons_are_referee_commands():
    meshcat = Meshcat()
    buttons = MeshcatButtons(meshcat)
    names = meshcat.GetButtonNames()
    assert any(n.startswith("hajime") for n in names) and any(n.startswith("mate") for n in names)
    rig = Rig()
    rig.ref.add_source(buttons)
    hajime = next(n for n in names if n.startswith("hajime"))
    meshcat._InjectWebsocketMessage(_msgpack_button(hajime))
    rig.sim.AdvanceTo(rig.ctx.get_time() + 0.02)
    s = rig.status
    assert s.mode == "fighting" and s.commands[-1].source == "meshcat"
    buttons.close()
    assert not meshcat.GetButtonNames()


def test_both_stations_take_the_referees_free():
    """The ICS and the simulated stations export their servos' free and halt inputs (the
    bout connects the referee's to them)."""
    for name in ("real", "sim"):         # the real port opens at initialization only
        # (no camera: the real scenario's RealSense is not plugged in here)
        station = make_station(dataclasses.replace(load_scenario(name), camera=NoCamera()))
        assert station.GetInputPort("free").size() == 1
        assert station.GetInputPort("halt").size() == 1      # the 待て's brake


def test_the_simulated_servos_go_limp_and_resume_from_where_the_arm_fell():
    station = make_station(load_scenario("sim"))
    sim = Simulator(station)
    ctx = sim.get_mutable_context()
    station.GetInputPort("position").FixValue(ctx, np.array(CHUDAN_RAD))
    free = station.GetInputPort("free")
    free.FixValue(ctx, [1.0])
    sim.AdvanceTo(0.5)
    assert station.GetOutputPort("status").Eval(ctx).mode == "free"
    fell = station.GetOutputPort("position_measured").Eval(ctx)
    assert np.abs(fell - CHUDAN_RAD).max() > 0.02     # gravity moves the limp (damped) arm
    cmd = station.GetOutputPort("position_commanded").Eval(ctx)
    np.testing.assert_allclose(cmd, fell, atol=0.01)         # the command follows the arm
    free.FixValue(ctx, [0.0])
    sim.AdvanceTo(2.0)
    assert station.GetOutputPort("status").Eval(ctx).mode == "running"
    np.testing.assert_allclose(station.GetOutputPort("position_measured").Eval(ctx),
                               CHUDAN_RAD, atol=0.01)


def test_the_halt_figures_count_the_mates_and_every_change_after_their_stop():
    """halts and halts_during_move count the same 待て's (the 止め's stop is not one), and a
    command that differs from the hold command after the stop, before はじめ, is counted."""
    times = np.round(np.arange(0.0, 4.0, 0.01), 6)
    q = np.tile(np.array(CHUDAN_RAD)[:, None], len(times))
    swing_ = (times >= 0.9) & (times <= 1.05)                 # moving at 待て (1.0), at rest by 1.05
    q[0, swing_] += np.cumsum(swing_[swing_]) * 1e-3
    q[0, times > 1.05] = q[0, swing_][-1]
    q[0, (times > 2.9)] += np.arange((times > 2.9).sum()) * 1e-3   # 止め's stop and way home
    commands = [CommandRecord(0.5, "hajime", "test", True), CommandRecord(1.0, "mate", "test", True),
                CommandRecord(2.0, "hajime", "test", True), CommandRecord(3.0, "yame", "test", True)]
    ref = SimpleNamespace(commands=commands, halts=[HaltRecord(1.0, 1.05, True),
                                                    HaltRecord(3.0, 3.3, True)])
    figures = halt_figures(ref, times, q)
    assert figures["halts"] == figures["halts_during_move"] == 1
    assert figures["commands_after_halt"] == 0
    assert figures["halt_latency_ms_max"] == pytest.approx(50.0)
    q[1, times == 1.5] += 1e-3                # a blip while held: one command not the hold
    assert halt_figures(ref, times, q)["commands_after_halt"] == 1
    q[1, (times > 1.6) & (times < 1.625)] -= 1e-3     # and two more, on another servo
    figures = halt_figures(ref, times, q)
    assert figures["commands_after_halt"] == 3 and figures["halt_latency_ms_max"] == \
        pytest.approx(50.0)
