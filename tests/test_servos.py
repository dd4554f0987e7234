"""The simulated servos follow a step no faster than the joint's limit and settle within 0.5 deg."""
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from shunjun_drake.robot import CHUDAN_RAD, JOINT_NAMES, resolve_robot
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.scenario import Scenario, SimServos

#: A posture with free space around it for the step tests (the front wind-up).
START_RAD = [0.8, 0.0, 1.2, 0.0, 0.3]

STEP_RAD = 0.6


def _step_response(scenario, q_cmd, duration_s):
    station = make_station(scenario)
    builder = DiagramBuilder()
    builder.AddSystem(station)
    log_meas = builder.AddSystem(VectorLogSink(5, publish_period=0.002))
    builder.Connect(station.GetOutputPort("position_measured"), log_meas.get_input_port())
    log_state = builder.AddSystem(VectorLogSink(10, publish_period=0.002))
    builder.Connect(station.GetOutputPort("plant_state"), log_state.get_input_port())
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    station.GetInputPort("position").FixValue(station.GetMyContextFromRoot(ctx), q_cmd)
    sim.AdvanceTo(duration_s)
    meas = log_meas.FindLog(ctx)
    state = log_state.FindLog(ctx)
    return station, ctx, meas.sample_times(), meas.data(), state.data()


@pytest.mark.parametrize("joint", range(5), ids=JOINT_NAMES)
def test_step_is_speed_limited_and_settles(joint):
    scenario = Scenario(initial_position_rad=list(START_RAD))
    robot = resolve_robot(scenario.true_robot)
    q_cmd = np.array(START_RAD)
    q_cmd[joint] += STEP_RAD
    vmax = robot.velocity_limit[joint]
    duration = STEP_RAD / vmax + 0.4
    station, ctx, t, q_meas, x = _step_response(scenario, q_cmd, duration)
    v = x[5 + joint]
    # The position never gets ahead of what the velocity limit allows from the start
    # (0.1 deg for the ICS quantisation of the reading) ...
    progress = np.abs(q_meas[joint] - START_RAD[joint])
    assert np.all(progress <= vmax * t + math.radians(0.1))
    # ... the speed never passes the limit by more than the PD's catch-up after
    # its start-up lag (the setpoint itself is capped at the limit) ...
    assert np.max(np.abs(v)) <= 1.06 * vmax
    # ... and it does run at the limit, like a servo, not sluggishly.
    assert np.max(np.abs(v)) >= 0.95 * vmax
    # Settles within 0.5 degrees of the command, on every joint.
    final = q_meas[:, -1]
    assert np.max(np.abs(final - q_cmd)) < math.radians(0.5)


def test_servo_angle_is_not_the_true_angle_until_calibrated():
    scenario = Scenario()  # true robot: seed_measured with its trims
    robot = resolve_robot(scenario.true_robot)
    q_cmd = np.array(CHUDAN_RAD)
    station, ctx, t, q_meas, x = _step_response(scenario, q_cmd, 0.3)
    np.testing.assert_allclose(q_meas[:, -1], q_cmd, atol=math.radians(0.3))
    # The true joint angle carries the trim: commanded + offset.
    np.testing.assert_allclose(x[:5, -1], q_cmd + robot.offsets, atol=math.radians(0.3))
    assert np.max(np.abs(robot.offsets)) > math.radians(2.5)


@pytest.mark.parametrize("bad, why", [
    (np.array([np.nan, 0, 0, 0, 0]), "finite"),
    (np.array([0, 0, 0, 0, 3.0]), "outside the limits"),
])
def test_nan_and_out_of_limit_commands_never_reach_the_servos(bad, why):
    scenario = Scenario()
    station, ctx, t, q_meas, x = _step_response(scenario, bad, 0.2)
    sctx = station.GetMyContextFromRoot(ctx)
    status = station.GetOutputPort("status").Eval(sctx)
    assert status.rejected_commands > 0
    assert why in status.last_error
    np.testing.assert_allclose(station.GetOutputPort("position_commanded").Eval(sctx), CHUDAN_RAD)
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(q_meas[:, -1], CHUDAN_RAD, atol=math.radians(0.5))


def test_the_servo_acts_on_a_command_after_its_delay():
    """servo_delay_s holds each joint's setpoint back by its delay: the response starts that
    much later and is otherwise the same."""
    q_cmd = np.array(START_RAD)
    q_cmd[2] += 0.3
    onset = []
    for delay in (0.0, 0.02):
        scenario = Scenario(initial_position_rad=list(START_RAD),
                            servos=SimServos(servo_delay_s=[0.0, 0.0, delay, 0.0, 0.0]))
        _, _, t, q_meas, _ = _step_response(scenario, q_cmd, 0.3)
        moved = np.abs(q_meas[2] - START_RAD[2]) > math.radians(0.2)
        onset.append(t[np.argmax(moved)])
        np.testing.assert_allclose(q_meas[:, -1], q_cmd, atol=math.radians(0.5))
    assert onset[1] - onset[0] == pytest.approx(0.02, abs=0.0021)
