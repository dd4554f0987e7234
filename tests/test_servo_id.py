"""Servo identification: against the ICS emulator's configured speed, acceleration and delay
(the IcsServoInterface over a real pty and pyserial, the servos moving in simulation time),
on the simulated servos, and its refusals before anything moves."""

import dataclasses
import json
import math

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed

from shunjun_drake.app.identify import run_identification
from shunjun_drake.cli import main
from shunjun_drake.errors import ConfigError, JointLimitError
from shunjun_drake.ics.emulator import EmulatedServo, IcsEmulator, default_servos
from shunjun_drake.robot import CHUDAN_RAD, JOINT_NAMES, load_robot_params, nominal, save_robot_params
from shunjun_drake.servo_id import plan_experiment
from shunjun_drake.servo_model import ServoDynamics, advance
from shunjun_drake.servos import servo_setpoint_step
from shunjun_drake.station.scenario import Scenario, SimServos, controller_robot, load_scenario

#: Known values the emulated servos are given, all different from the robot's defaults.
DYNAMICS = ServoDynamics(speed_rad_s=[4.0, 5.0, 5.5, 6.0, 6.5],
                         acceleration_rad_s2=[60.0, 90.0, 70.0, 150.0, 200.0],
                         delay_s=[0.012, 0.015, 0.02, 0.008, 0.01])


def _ics_scenario(port):
    """diagrams/real.yaml on `port` with a reply margin a busy machine meets."""
    s = load_scenario("real")
    return dataclasses.replace(s, servos=dataclasses.replace(s.servos, port=port, timeout_s=0.1))


@pytest.fixture
def emu(stepped_clock):
    """The emulator with DYNAMICS, recording every position target its servos accept."""
    targets = []
    servos = default_servos(dynamics=DYNAMICS)
    for s in servos:
        command = s.command
        s.command = lambda now, target, _c=command, _id=s.id: (targets.append((_id, target)),
                                                                _c(now, target))
    with IcsEmulator(servos, clock=stepped_clock) as e:
        e.targets = targets
        yield e


def _errors_pct(fit, j):
    return [100 * abs(fit.speed_rad_s / DYNAMICS.speed_rad_s[j] - 1),
            100 * abs(fit.acceleration_rad_s2 / DYNAMICS.acceleration_rad_s2[j] - 1),
            100 * abs(fit.delay_s / DYNAMICS.delay_s[j] - 1)]


def _check_recovered(result, emu):
    for fit in result.fits:
        j = JOINT_NAMES.index(fit.joint)
        assert max(_errors_pct(fit, j)) <= 5.0, (fit, DYNAMICS)
        assert fit.servo_id == j and fit.rms_residual_rad < math.radians(0.05)
    # Every command the servos got lies within the joint limits (in counts, as sent).
    robot = controller_robot(_ics_scenario(emu.port))
    maps = _ics_scenario(emu.port).servos.joint_maps()
    for sid, target in emu.targets:
        lo, hi = sorted(maps[sid].ics_range(robot.lower[sid], robot.upper[sid]))
        assert lo <= target <= hi


def test_identification_recovers_the_emulators_speed_acceleration_and_delay(emu, stepped_clock):
    joints = ["shoulder_pitch", "wrist_pitch"]
    result = run_identification(_ics_scenario(emu.port), joints=joints, clock=stepped_clock)
    assert [f.joint for f in result.fits] == joints
    _check_recovered(result, emu)
    assert result.provenance.backend == "ics" and result.provenance.port == emu.port
    # one joint at a time, the others (and the joints not identified) held at chudan
    log = result.log
    for j, (t0, t1) in result.experiment.windows.items():
        during = (log.t >= t0) & (log.t <= t1)
        others = np.delete(log.commanded[during], j, axis=1)
        np.testing.assert_allclose(others, np.delete(np.array([CHUDAN_RAD]), j, axis=1)
                                   .repeat(during.sum(), 0), atol=1e-3)
        assert np.ptp(log.measured[during, j]) > 0.45


@pytest.mark.slow
def test_identification_of_all_five_joints_on_the_emulator(emu, stepped_clock):
    result = run_identification(_ics_scenario(emu.port), clock=stepped_clock)
    assert len(result.fits) == 5
    _check_recovered(result, emu)


def test_the_moves_stay_inside_the_limits_less_a_margin():
    robot = nominal()
    exp = plan_experiment(robot, CHUDAN_RAD, amplitude_rad=0.5)
    lo, hi = exp.extremes()
    assert np.all(lo >= robot.lower + 0.05 - 1e-12) and np.all(hi <= robot.upper - 0.05 + 1e-12)
    # the shoulder (0.27 rad above its lower limit at chudan) moves up, the elbow down
    assert hi[0] == pytest.approx(CHUDAN_RAD[0] + 0.5) and lo[2] == pytest.approx(CHUDAN_RAD[2] - 0.5)
    # one joint at a time: the others at home
    for j, (t0, t1) in exp.windows.items():
        for t in np.linspace(t0, t1, 50):
            q = exp.value(t)
            assert np.all(np.delete(q, j) == np.delete(np.asarray(CHUDAN_RAD), j))


@pytest.mark.parametrize("kw, error, words", [
    (dict(joints=["elbow"]), ConfigError, "unknown joint 'elbow'"),
    (dict(joints=["forearm_twist"], amplitude_rad=2.5), JointLimitError, "at most 2.306"),
    (dict(amplitude_rad=0.01), JointLimitError, "too small"),
])
def test_bad_requests_are_refused_before_anything_moves(emu, stepped_clock, kw, error, words):
    with pytest.raises(error, match=words):
        run_identification(_ics_scenario(emu.port), clock=stepped_clock, **kw)
    assert emu.commands == 0


def test_cli_refuses_to_overwrite_or_write_a_shipped_robot_before_moving(emu, tmp_path, capsys):
    robot_yaml = tmp_path / "robot.yaml"
    save_robot_params(nominal(), robot_yaml)
    scenario = dataclasses.replace(_ics_scenario(emu.port), robot=str(robot_yaml))
    path = tmp_path / "real.yaml"
    path.write_text(yaml_dump_typed(scenario, schema=Scenario))
    before = robot_yaml.read_text()
    # the scenario's own robot file exists: --force is needed
    assert main(["servo", "identify", "--scenario", str(path)]) == 1
    assert "exists; pass --force" in capsys.readouterr().err
    # an explicit --output that exists: refused by the parser
    assert main(["servo", "identify", "--scenario", str(path), "--output", str(robot_yaml)]) == 2
    # the shipped scenario names the shipped robot: --output is needed
    assert main(["servo", "identify", "--port", emu.port]) == 1
    assert "pass --output" in capsys.readouterr().err
    assert main(["servo", "identify", "--scenario", str(path), "--output",
                 str(tmp_path / "new.yaml"), "--amplitude", "2"]) == 2
    assert emu.commands == 0 and robot_yaml.read_text() == before


def test_cli_identifies_the_simulated_servos_and_the_planner_reads_the_result(tmp_path, capsys):
    """On a `!SimServos` scenario (the MultibodyPlant under the arm's own load): the robot
    YAML gets the values and their provenance; the scenario naming it plans with them."""
    robot_yaml = tmp_path / "robot.yaml"
    save_robot_params(nominal(), robot_yaml)
    scenario = Scenario(robot=str(robot_yaml), servos=SimServos(
        servo_delay_s=[0.0, 0.0, 0.0, 0.0, 0.02]))
    path = tmp_path / "sim.yaml"
    path.write_text(yaml_dump_typed(scenario, schema=Scenario))
    code = main(["servo", "identify", "--scenario", str(path), "--joints", "wrist_pitch",
                 "--force"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0 and out["backend"] == "sim"
    robot = load_robot_params(robot_yaml)
    ident = robot.servo_identification
    assert ident.backend == "sim" and ident.date and ident.scenario == str(path)
    [fit] = ident.joints
    assert fit.joint == "wrist_pitch" and fit.samples > 100
    # The simulated wrist: 5.24 rad/s (the true robot's limit), 120 rad/s^2 and 20 ms of
    # delay (plus a step of the discrete plant) under its PD loop and load.
    assert fit.speed_rad_s == pytest.approx(5.24, rel=0.05)
    assert fit.acceleration_rad_s2 == pytest.approx(120.0, rel=0.1)
    assert 0.02 <= fit.delay_s <= 0.027
    # written as the planner's limits, the other joints left as they were
    assert robot.velocity_limit_rad_s[4] == fit.speed_rad_s
    assert robot.acceleration_limit_rad_s2[4] == fit.acceleration_rad_s2
    assert robot.servo_delay_s[4] == fit.delay_s
    assert robot.velocity_limit_rad_s[:4] == nominal().velocity_limit_rad_s[:4]
    ctrl = controller_robot(scenario)
    assert ctrl.acceleration_limit[4] == fit.acceleration_rad_s2


def test_advance_is_the_time_optimal_run_a_fine_step_simulation_gives(rng):
    for _ in range(50):
        vmax, amax = rng.uniform(1, 7), rng.uniform(20, 300)
        x, target, dt = rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.01, 0.5)
        v = rng.uniform(-1, 1) * math.sqrt(2 * amax * abs(target - x))  # can still stop
        got = advance(x, v, target, vmax, amax, dt)
        sp, r = [x], [v]
        for _ in range(int(round(dt / 5e-5))):
            sp, r = servo_setpoint_step([target], sp, r, [vmax], [amax], 5e-5)
        assert got[0] == pytest.approx(sp[0], abs=2e-3)
        # in pieces it is the same run
        xs, vs = x, v
        for _ in range(7):
            xs, vs = advance(xs, vs, target, vmax, amax, dt / 7)
        assert (xs, vs) == pytest.approx(got, abs=1e-9)


def test_emulator_dynamics_file_is_range_checked(tmp_path, capsys):
    bad = tmp_path / "dyn.yaml"
    bad.write_text("delay_s: [0.01, 0.01, 0.5, 0.01, 0.01]\n")
    assert main(["servo", "emulate", "--dynamics", str(bad), "--duration", "0.01"]) == 1
    err = capsys.readouterr().err
    assert "delay_s[2]" in err and "0.2" in err
    servo = EmulatedServo(id=3)
    assert math.isinf(servo.acceleration_rad_s2) and servo.delay_s == 0.0  # the old behaviour
