"""IcsServoInterface in Drake diagrams, against the pty emulator.

The emulated servos move in simulation time (a SteppedClock that follows the
Simulator), so what they report does not depend on how fast the machine runs
the loop; the reply margin is one a busy machine meets.
"""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.ics.config import IcsServos
from shunjun_drake.ics.emulator import IcsEmulator
from shunjun_drake.ics.interface import IcsServoInterface, add_ics_servo_interface
from shunjun_drake.robot import nominal
from shunjun_drake.servo_model import RATED_SPEED_RAD_S
from shunjun_drake.servo_status import ServoStatus

#: reply margin [s]: long enough for a loaded machine to answer in (every injected
#: silence costs one margin per attempt, so not longer)
MARGIN_S = 0.05


@pytest.fixture
def emu(stepped_clock):
    with IcsEmulator(clock=stepped_clock) as e:
        yield e


def _cfg(emu, **kw):
    kw.setdefault("timeout_s", MARGIN_S)
    kw.setdefault("soft_start_ramp_s", 0.0)
    return IcsServos(port=emu.port, **kw)


def _rig(emu, source, cfg=None, bus=None):
    b = DiagramBuilder()
    src = b.AddSystem(source)
    cfg = cfg or _cfg(emu)
    if bus is None:
        ics = add_ics_servo_interface(b, cfg, nominal())
    else:
        ics = b.AddSystem(IcsServoInterface(cfg, nominal(), bus=bus))
    b.Connect(src.get_output_port(), ics.get_input_port(0))
    logs = {}
    for name in ("position_commanded", "position_measured", "state_estimated"):
        logs[name] = b.AddSystem(VectorLogSink(ics.GetOutputPort(name).size()))
        b.Connect(ics.GetOutputPort(name), logs[name].get_input_port())
    d = b.Build()
    sim = Simulator(d)
    emu.clock.follow(sim)
    return sim, ics, logs


def _status(sim, ics) -> ServoStatus:
    return ics.GetOutputPort("status").Eval(ics.GetMyContextFromRoot(sim.get_context()))


def _emu_targets_rad(emu, cfg):
    maps = cfg.joint_maps()
    return np.array([maps[j].to_rad(emu.servos[cfg.ids[j]].target_ics) for j in range(5)])


def test_ports_and_no_feedthrough(emu):
    ics = IcsServoInterface(_cfg(emu), nominal())
    assert [ics.get_input_port(i).get_name() for i in range(ics.num_input_ports())] == [
        "position", "free", "halt"]
    assert ics.get_input_port(0).size() == 5 and ics.get_input_port(1).size() == 1
    assert ics.get_input_port(2).size() == 1
    sizes = {ics.get_output_port(i).get_name(): ics.get_output_port(i)
             for i in range(ics.num_output_ports())}
    assert list(sizes) == ["position_commanded", "position_measured", "state_estimated",
                           "status"]
    assert [sizes[n].size() for n in list(sizes)[:3]] == [5, 5, 10]
    assert isinstance(sizes["status"].Allocate().get_value(), ServoStatus)
    assert not ics.HasAnyDirectFeedthrough()


def test_tracks_a_trajectory_within_servo_speed(emu):
    # a slow move the servos can follow, then a step they must slew through
    ts = [0.0, 0.2, 0.6, 0.62, 1.0]
    q_a = [0.785, 0.0, 0.4, 0.0, 0.0]
    q_b = [0.3, 0.8, 0.9, -0.8, 0.8]
    q_c = [1.8, -0.5, 0.9, -0.8, -0.6]
    Q = np.array([q_a, q_a, q_b, q_c, q_c]).T
    traj = PiecewisePolynomial.FirstOrderHold(ts, Q)
    cfg = _cfg(emu)
    sim, ics, logs = _rig(emu, TrajectorySource(traj), cfg)
    sim.AdvanceTo(1.0)
    st = _status(sim, ics)
    assert st.backend == "ics" and st.mode == "running" and st.last_error == ""
    assert all(h.failures == 0 and h.transactions >= 95 for h in st.health)
    log_m = logs["position_measured"].FindLog(sim.get_context())
    t, qm = log_m.sample_times(), log_m.data()
    # the slow ramp (up to 1.6 rad/s) is followed closely: lag of at most ~2 periods
    mid = (t > 0.3) & (t < 0.58)
    q_des = np.array([traj.value(x).ravel() for x in t[mid]]).T
    np.testing.assert_allclose(qm[:, mid], q_des, atol=0.08)
    # the step is slewed no faster than each servo's rated speed (over 0.1 s windows)
    w = 10
    rates = np.abs(qm[:, w:] - qm[:, :-w]) / (t[w:] - t[:-w])[None, :]
    speeds = np.array(RATED_SPEED_RAD_S)
    assert (rates.max(axis=1) <= speeds * 1.3).all(), rates.max(axis=1)
    # ... and the shoulder (needs 1.5 rad at 4.76 rad/s: ~0.32 s) is at full speed a while
    assert rates[0].max() >= 0.8 * speeds[0]
    np.testing.assert_allclose(qm[:, -1], q_c, atol=2e-3)
    # the velocity estimate saw the slew
    x = logs["state_estimated"].FindLog(sim.get_context()).data()
    assert np.abs(x[5]).max() > 0.5 * speeds[0]


def test_nan_and_out_of_limit_inputs_are_never_sent(emu):
    cfg = _cfg(emu)
    good = np.array([0.5, 0.1, 0.2, 0.0, 0.0])
    src = ConstantVectorSource(good)
    sim, ics, logs = _rig(emu, src, cfg)
    sim.AdvanceTo(0.05)
    np.testing.assert_allclose(_emu_targets_rad(emu, cfg), good, atol=1e-3)
    src_ctx = src.GetMyContextFromRoot(sim.get_context())
    robot = nominal()
    for bad, joint in (([0.5, math.nan, 0.2, 0.0, 0.0], "upper_arm_twist"),
                       ([0.5, 0.1, robot.upper[2] + 0.1, 0.0, 0.0], "elbow_pitch")):
        src.get_mutable_source_value(src_ctx).set_value(np.array(bad))
        before = _status(sim, ics).rejected_commands
        sim.AdvanceTo(sim.get_context().get_time() + 0.05)
        st = _status(sim, ics)
        assert st.rejected_commands >= before + 4
        assert f"`{joint}`" in st.last_error
        np.testing.assert_allclose(_emu_targets_rad(emu, cfg), good, atol=1e-3)
        cmd = ics.GetOutputPort("position_commanded").Eval(ics.GetMyContextFromRoot(
            sim.get_context()))
        np.testing.assert_allclose(cmd, good, atol=1e-9)
    # a good command again is followed
    src.get_mutable_source_value(src_ctx).set_value(good + 0.1)
    sim.AdvanceTo(sim.get_context().get_time() + 0.05)
    np.testing.assert_allclose(_emu_targets_rad(emu, cfg), good + 0.1, atol=1e-3)


def test_soft_start_captures_then_ramps(emu):
    cfg = _cfg(emu, soft_start_ramp_s=0.5)
    maps = cfg.joint_maps()
    start = np.array([0.2, -0.3, 1.0, 0.4, -0.2])
    for j in range(5):
        s = emu.servos[j]
        s.position_ics = float(maps[j].to_ics(start[j]))
        s.free = True
    goal = np.array([0.6, 0.1, 0.5, 0.0, 0.2])
    sim, ics, logs = _rig(emu, ConstantVectorSource(goal), cfg)
    sim.Initialize()
    # captured and held where they were
    np.testing.assert_allclose(_emu_targets_rad(emu, cfg), start, atol=1e-3)
    assert not any(s.free for s in emu.servos.values())
    sim.AdvanceTo(0.25)
    cmd = logs["position_commanded"].FindLog(sim.get_context()).data()
    np.testing.assert_allclose(cmd[:, -1], start + 0.5 * (goal - start), atol=0.03)
    sim.AdvanceTo(0.6)
    np.testing.assert_allclose(_emu_targets_rad(emu, cfg), goal, atol=1e-3)


@pytest.mark.parametrize("policy", ["hold", "free"])
def test_fault_policy_hold_then_safe_stop(emu, policy):
    cfg = _cfg(emu, max_consecutive_failures=5, safe_stop=policy, retries=1)
    q0 = np.array([0.5, 0.1, 0.2, 0.0, 0.0])
    src = ConstantVectorSource(q0)
    sim, ics, logs = _rig(emu, src, cfg)
    sim.AdvanceTo(0.03)
    assert _status(sim, ics).mode == "running"
    # servo 2 browns out for 2 updates (2 attempts each): hold, then recover
    emu.inject("no_reply", count=4, servo_id=2)
    src.get_mutable_source_value(src.GetMyContextFromRoot(sim.get_context())).set_value(q0 + 0.2)
    sim.AdvanceTo(0.04)
    st = _status(sim, ics)
    assert st.mode == "holding" and "servo 2" in st.last_error
    sim.AdvanceTo(0.08)
    st = _status(sim, ics)
    assert st.mode == "running" and st.health[2].consecutive_failures == 0
    np.testing.assert_allclose(_emu_targets_rad(emu, cfg), q0 + 0.2, atol=1e-3)
    # servo 2 goes silent for good: safe stop after 5 failed updates
    emu.inject("no_reply", count=1000, servo_id=2)
    sim.AdvanceTo(0.2)
    st = _status(sim, ics)
    assert st.mode == f"safe_stop_{policy}" and "safe stop" in st.last_error
    assert st.health[2].consecutive_failures >= 5
    others = [emu.servos[i] for i in (0, 1, 3, 4)]
    if policy == "free":
        assert all(s.free for s in others)
    else:
        assert not any(s.free for s in others)
    # the safe stop is latched: a new input is not followed
    src.get_mutable_source_value(src.GetMyContextFromRoot(sim.get_context())).set_value(q0)
    sim.AdvanceTo(0.25)
    if policy == "hold":
        np.testing.assert_allclose(_emu_targets_rad(emu, cfg)[[0, 1, 3, 4]],
                                   (q0 + 0.2)[[0, 1, 3, 4]], atol=1e-3)


def test_random_faults_never_crash_and_are_counted(emu):
    emu.fault_rate = 0.05
    emu.late_s = 4 * MARGIN_S  # late: after the bus has given up on it
    cfg = _cfg(emu, max_consecutive_failures=1000)
    ts = np.linspace(0, 0.5, 6)
    Q = np.array([[0.5 + 0.3 * np.sin(6 * t), 0.2, 0.3, 0.1 * t, -0.1] for t in ts]).T
    sim, ics, logs = _rig(emu, TrajectorySource(PiecewisePolynomial.FirstOrderHold(ts, Q)), cfg)
    sim.AdvanceTo(0.5)
    st = _status(sim, ics)
    assert st.mode in ("running", "holding")
    assert sum(h.retries + h.failures for h in st.health) >= 0.8 * sum(emu.faults.values()) > 0


def test_a_silent_servo_at_start_is_captured_later(emu):
    cfg = _cfg(emu)
    emu.inject("no_reply", count=2, servo_id=4)  # capture's free command fails twice
    sim, ics, logs = _rig(emu, ConstantVectorSource(np.zeros(5) + 0.1), cfg)
    sim.Initialize()
    st = _status(sim, ics)
    assert st.mode == "starting" and "`wrist_pitch` (servo 4)" in st.last_error
    sim.AdvanceTo(0.05)
    assert _status(sim, ics).mode == "running"
    np.testing.assert_allclose(_emu_targets_rad(emu, cfg), np.zeros(5) + 0.1, atol=1e-3)


def test_station_real_matches_sim_ports(emu):
    station = pytest.importorskip("shunjun_drake.station")
    import pathlib
    real_yaml = pathlib.Path(__file__).resolve().parent.parent / "diagrams" / "real.yaml"
    real = station.load_scenario(real_yaml, overrides=f"servos: !IcsServos {{port: {emu.port}, "
                                                      f"timeout_s: {MARGIN_S}}}\n"
                                                      f"camera: !NoCamera {{}}")
    assert isinstance(real.servos, IcsServos) and real.servos.port == emu.port
    sim_scn = station.load_scenario(real_yaml.parent / "sim.yaml")
    d_real = station.make_station(real)
    d_sim = station.make_station(sim_scn)

    def ports(d):
        ins = {d.get_input_port(i).get_name(): d.get_input_port(i).size()
               for i in range(d.num_input_ports())}
        outs = {}
        for i in range(d.num_output_ports()):
            p = d.get_output_port(i)
            outs[p.get_name()] = p.size() if p.get_data_type().name == "kVectorValued" else "abstract"
        return ins, outs
    ri, ro = ports(d_real)
    si, so = ports(d_sim)
    assert ri == si
    for name in ("position_commanded", "position_measured", "state_estimated", "status",
                 "query_object", "plant_state"):
        assert ro[name] == so[name], name
    # and it runs against the emulator
    sim = Simulator(d_real)
    emu.clock.follow(sim)
    d_real.get_input_port(d_real.GetInputPort("position").get_index()).FixValue(
        sim.get_mutable_context(), np.array(real.initial_position_rad))
    sim.AdvanceTo(0.05)
    st = d_real.GetOutputPort("status").Eval(sim.get_context())
    assert st.backend == "ics" and st.health[0].transactions >= 5
