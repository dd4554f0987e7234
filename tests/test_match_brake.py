"""The 待て's one brake command (match/brake.py): predicted, checked, sent once, kept.

The RefereeSystem alone (a swing the planner runs), a planned men strike against
the planning model's opponent (the collision check that refuses the one command),
and the real bus: the referee over an IcsServoInterface and the ICS emulator whose
servos have the planner's speed and acceleration, read back from the emulator's
byte log and the servos' replies.
"""

from types import SimpleNamespace

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import ConstantValueSource, TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.ics.config import IcsServos
from shunjun_drake.ics.emulator import IcsEmulator, default_servos, read_byte_log
from shunjun_drake.ics.interface import IcsServoInterface
from shunjun_drake.match.brake import HoldMove, plan_brake, servo_dynamics
from shunjun_drake.match.commands import QueueSource, RefereeScript, ScriptEvent, ScriptSource
from shunjun_drake.match.figures import bus_commands, bus_halt_figures
from shunjun_drake.match.halt import stop_along
from shunjun_drake.match.referee import RefereeSystem
from shunjun_drake.planning.collision import check_collisions
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import try_plan_strike
from shunjun_drake.planning.spline import HermiteSpline
from shunjun_drake.planning.strike import StrikeRequest
from shunjun_drake.planning.system import PlannerStatus
from shunjun_drake.robot import CHUDAN_RAD, RobotParams
from shunjun_drake.scene.placement import OpponentPlacement
from tests.test_match_referee import Rig, braking_swing, wire_referee_to_servos

ROBOT = RobotParams()
V, A = ROBOT.velocity_limit, ROBOT.acceleration_limit


def test_a_mate_sends_the_stops_rest_once_in_its_first_tick_and_keeps_it():
    rig = Rig()
    rig.press("hajime")
    swing = braking_swing()
    start = rig.plan(swing)
    rig.sim.AdvanceTo(start + 0.4 * swing.end_time())
    rig.queue.push("mate")
    times, sent = [], []
    while rig.ctx.get_time() < start + 0.6:
        rig.sim.AdvanceTo(rig.ctx.get_time() + rig.ref.period_s)
        times.append(rig.ctx.get_time())
        sent.append(rig.ref.GetOutputPort("position").Eval(rig.ctx).copy())
    s = rig.status
    halt = s.halts[-1]
    assert halt.during_move and not halt.fallback and halt.stopped_s == halt.command_s
    # from the first tick on one command: where the stop along the path comes to rest
    stop = stop_along(swing, halt.command_s - start, V, A)
    for q in sent:
        np.testing.assert_array_equal(q, sent[0])
    np.testing.assert_allclose(sent[0], stop.q(stop.duration_s), atol=1e-12)
    assert s.mode == "halted" and 0.0 < halt.brake_s < 0.4
    assert rig.press("mate").commands[-1].note == "already halted"      # 待て twice
    assert len(rig.status.halts) == 1


def test_the_servos_predicted_motion_is_within_their_limits_and_ends_on_the_command():
    path = braking_swing()
    brake = plan_brake(path, 0.4 * path.end_time(), ROBOT)
    assert brake.ok, brake.reason
    dt = np.diff(brake.times)
    v = np.diff(brake.q, axis=0) / dt[:, None]
    assert (np.abs(v) <= V * (1 + 1e-6)).all()
    a = np.diff(v, axis=0) / dt[1:, None]
    assert (np.abs(a) <= A * 1.01 + 1e-6).all()
    np.testing.assert_allclose(brake.q[-1], brake.command, atol=1e-12)
    assert (brake.q >= ROBOT.lower).all() and (brake.q <= ROBOT.upper).all()
    assert isinstance(brake.hold(), HoldMove) and brake.hold().tau_end == brake.stop.tau_end


@pytest.fixture(scope="module")
def men():
    """A planned men strike at the planning model's opponent."""
    model = PlanningModel(ROBOT, opponent=OpponentPlacement())
    target = model.target_centre_O_to_A("men")
    plan = try_plan_strike(StrikeRequest("men", [float(v) for v in target], "", 1), model=model)
    return model, plan


def test_a_brake_that_would_touch_what_it_may_not_is_refused_naming_the_pair(men):
    model, plan = men
    tau = 0.99 * plan.contact_time_s            # the shinai a hair from the men
    assert plan_brake(plan.trajectory, tau, ROBOT, model=model, target="men").ok
    refused = plan_brake(plan.trajectory, tau, ROBOT, model=model, target="kote")
    assert not refused.ok and "shinai_valid" in refused.reason and "men" in refused.reason
    early = plan_brake(plan.trajectory, 0.5 * plan.contact_time_s, ROBOT, model=model,
                       target="kote")
    assert early.ok                              # far from the men: nothing to touch


def test_a_refused_brake_falls_back_to_the_stepwise_stop_and_is_counted(men):
    model, plan = men
    rig = Rig(model)
    rig.press("hajime")
    # the men's swing, taken for a kote: its brake near the men touches what it may not
    start = rig.plan(plan.trajectory, technique="kote")
    rig.sim.AdvanceTo(start + 0.99 * plan.contact_time_s - 0.004)
    s = rig.press("mate", wait_s=0.005)
    halt = s.halts[-1]
    assert halt.during_move and halt.fallback and s.mode == "stopping"
    assert not isinstance(s.move, HoldMove)                # stepwise along the path
    rig.sim.AdvanceTo(rig.ctx.get_time() + 0.5)
    assert rig.status.mode == "halted"


T_PLAN = 0.3


def _braking_on_the_bus(emu, clock, sources, probe=None):
    """The referee (over a swing planned from T_PLAN) -> the real servo interface on the
    emulator's bus, the arm at chudan; `probe` a system added after them. Returns the
    simulator, the referee, the measured-position log and the swing."""
    swing = braking_swing()
    knots = np.r_[0.0, swing.t + T_PLAN]
    held = HermiteSpline(knots, np.vstack([swing.q[:1], swing.q]),
                         np.vstack([np.zeros((1, 5)), swing.qd]))
    model = PlanningModel(ROBOT, opponent=OpponentPlacement())
    b = DiagramBuilder()
    ref = b.AddSystem(RefereeSystem(ROBOT, CHUDAN_RAD, sources=sources, model=model))
    planner = b.AddSystem(TrajectorySource(held.to_piecewise_polynomial()))
    plan = SimpleNamespace(trajectory=swing, duration_s=swing.end_time(),
                           contact_time_s=swing.end_time(),
                           request=SimpleNamespace(technique="men"))
    status = b.AddSystem(ConstantValueSource(AbstractValue.Make(PlannerStatus(
        request_id=1, ok=True, plan=plan, start_time_s=T_PLAN))))
    busy = b.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        [0.0, T_PLAN, 5.0], [[0.0, 1.0, 1.0]])))          # the planner busy from T_PLAN
    ics = b.AddSystem(IcsServoInterface(IcsServos(port=emu.port, timeout_s=0.05,
                                                  soft_start_ramp_s=0.0), ROBOT))
    measured = b.AddSystem(VectorLogSink(5, publish_period=0.01))
    b.Connect(planner.get_output_port(), ref.GetInputPort("position"))
    b.Connect(busy.get_output_port(), ref.GetInputPort("busy"))
    b.Connect(status.get_output_port(), ref.GetInputPort("plan_figures"))
    wire_referee_to_servos(b, ref, ics)
    b.Connect(ics.GetOutputPort("position_measured"), measured.get_input_port())
    if probe is not None:
        b.AddSystem(probe)
    sim = Simulator(b.Build())
    clock.follow(sim)
    maps = IcsServos().joint_maps()
    for s in emu.servos.values():        # the arm at chudan, the servos holding it
        s.position_ics = float(maps[s.id].to_ics(CHUDAN_RAD[s.id]))
    return sim, ref, measured, swing


def _last_command(servo) -> int:
    """The last position command an emulated servo was sent (pending its delay or not)."""
    return int(servo._pending[-1][1]) if servo._pending else int(servo.target_ics)


class _Probe(LeafSystem):
    """Records, at one event at `at_s` (an unrestricted update, as a camera frame's render
    is), the last command each emulated servo was sent."""

    def __init__(self, emu, at_s: float):
        super().__init__()
        self.seen: list[tuple[float, dict]] = []
        self._emu = emu
        self.DeclarePeriodicUnrestrictedUpdateEvent(100.0, at_s, self._look)

    def _look(self, context, state):
        self.seen.append((context.get_time(),
                          {sid: _last_command(s) for sid, s in self._emu.servos.items()}))
        return EventStatus.DidNothing()


def test_the_referees_brake_is_on_the_bus_before_the_next_event_runs(stepped_clock):
    """待て during a move at a referee tick that is not a servo update's (0.435 s: the
    updates are at 0.35 and 0.36): the referee's halt sends the one brake command at the
    end of its own step, so an event just after it (+0.1 ms; on HIL the camera's render,
    tens of ms) finds every servo already sent the brake, and nothing after changes it.
    (Before, the brake waited for the next servo update, after that event: the probe saw
    the path's last command.)"""
    t_mate = 0.355
    maps = IcsServos().joint_maps()
    with IcsEmulator(default_servos(dynamics=servo_dynamics(ROBOT)), clock=stepped_clock) as emu:
        probe = _Probe(emu, t_mate + 1e-4)
        script = ScriptSource(RefereeScript([ScriptEvent(0.1, "hajime"),
                                             ScriptEvent(t_mate - 1e-6, "mate")]))
        sim, ref, _, swing = _braking_on_the_bus(emu, stepped_clock, [script], probe)
        ctx = sim.get_mutable_context()
        sim.AdvanceTo(t_mate - 0.001)
        before = {sid: _last_command(s) for sid, s in emu.servos.items()}
        sim.AdvanceTo(t_mate + 0.5)
        r = ref.GetOutputPort("referee").Eval(ref.GetMyContextFromRoot(ctx))
        final = {sid: _last_command(s) for sid, s in emu.servos.items()}
    halt = r.halts[-1]
    assert halt.during_move and not halt.fallback and halt.command_s == pytest.approx(t_mate)
    stop = stop_along(swing, t_mate - T_PLAN, V, A)
    brake = {sid: int(maps[sid].to_ics(stop.q(stop.duration_s)[sid])) for sid in final}
    assert final == brake and before != brake         # the arm was still on its path
    assert probe.seen == [(pytest.approx(t_mate + 1e-4), brake)]


def test_on_the_bus_the_servos_brake_on_one_command_within_the_limits(stepped_clock, tmp_path):
    """The referee over the real servo interface and the emulator (its servos at the
    planner's speed and acceleration): after the 待て the byte log holds one new command
    per servo, kept; the servos' replies stop within the joint limits, clear of the
    opponent, where the stop along the path rests."""
    log_path = tmp_path / "bytes.log"
    servos = default_servos(dynamics=servo_dynamics(ROBOT))
    with IcsEmulator(servos, clock=stepped_clock, byte_log=log_path) as emu:
        queue = QueueSource("test")
        sim, ref, measured, swing = _braking_on_the_bus(emu, stepped_clock, [queue])
        t_plan = T_PLAN
        model = PlanningModel(ROBOT, opponent=OpponentPlacement())
        ctx = sim.get_mutable_context()
        maps = IcsServos().joint_maps()
        sim.AdvanceTo(0.1)
        queue.push("hajime")
        t_mate = t_plan + 0.4 * swing.end_time()
        sim.AdvanceTo(t_mate)
        queue.push("mate")
        sim.AdvanceTo(t_mate + 0.8)
        r = ref.GetOutputPort("referee").Eval(ref.GetMyContextFromRoot(ctx))
        q = measured.FindLog(ctx).data().T
    halt = r.halts[-1]
    assert halt.during_move and not halt.fallback and r.mode == "halted"
    entries = read_byte_log(log_path)
    figures = bus_halt_figures(r, entries)
    assert figures["commands_before_hold_max"] <= 1 and figures["commands_after_halt"] == 0
    wall = r.commands[-1].wall_s
    stop = stop_along(swing, halt.command_s - t_plan, V, A)
    for sid, (times, counts) in bus_commands(entries).items():
        after = counts[times > wall]
        assert len(set(after[1:])) == 1 and after[-1] == maps[sid].to_ics(stop.q(
            stop.duration_s)[sid])
    # the arm itself: within the limits, clear of everything, at rest where the stop rests
    assert (q >= ROBOT.lower - 1e-3).all() and (q <= ROBOT.upper + 1e-3).all()
    np.testing.assert_allclose(q[-1], stop.q(stop.duration_s), atol=2e-3)
    moved = q[1:]
    check_collisions(model, HermiteSpline(np.arange(len(moved)) * 0.01, moved,
                                          np.gradient(moved, 0.01, axis=0)), None)
    v = np.abs(np.diff(q, axis=0)) / 0.01
    assert (v.max(axis=0) <= V * 1.1).all()
