"""`shunjun run`: drive the robot from a scenario -- the real servos or the ICS emulator.

The station is built from the scenario (the shipped `real` by default;
`--port` and `--baud` override its `servos`), the servos soft-start into the
chudan guard, then the chosen motion plays in real time: `home` holds the
guard; `men`, `kote`, `do` or `tsuki` plays that strike as the StrikePlanner
plans it (constrained IK, wind-up, toppra, every limit and the swing's
clearance checked) in the controller's (calibrated) model, at the scenario's
opponent placement. The run ends with one JSON line: the plan's figures,
tracking error, transactions, retries and failures per servo.
"""

import logging
import math
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.errors import ConfigError
from shunjun_drake.robot import CHUDAN_RAD
from shunjun_drake.station.builder import Station, make_station
from shunjun_drake.station.scenario import Scenario

log = logging.getLogger(__name__)

MOTIONS = ("home", "men", "kote", "do", "tsuki")


def planned_strike(station: Station, technique: str):
    """The StrikePlan for `technique` at the station's opponent, in the station's controller
    model (the calibration's camera pose for the camera's collision box, when calibrated)."""
    from shunjun_drake.planning.model import PlanningModel
    from shunjun_drake.planning.planner import plan_strike, warm_up
    from shunjun_drake.planning.strike import StrikeRequest
    from shunjun_drake.rules import TECHNIQUE_TARGET
    scenario = station.scenario
    camera_pose = scenario.camera_pose
    if scenario.calibration:
        from shunjun_drake.app.match import camera_pose_from
        from shunjun_drake.calibration import load_calibration
        camera_pose = camera_pose_from(load_calibration(scenario.calibration))
    model = PlanningModel(station.controller_robot, opponent=scenario.opponent,
                          camera_pose=camera_pose)
    target = model.target_centre_O_to_A(TECHNIQUE_TARGET[technique])
    warm_up(model)              # one-time costs first, so plan_ms is the plan's own time
    return plan_strike(StrikeRequest(technique, [float(v) for v in target], "", 1), model=model)


def motion_trajectory(station: Station, motion: str, *, preroll_s: float,
                      hold_s: float) -> tuple[PiecewisePolynomial, float, dict]:
    """Servo-angle trajectory for `motion` on `station`, starting with `preroll_s` held at
    its start.

    Returns (trajectory, time the motion itself starts, the plan's figures).
    """
    scenario = station.scenario
    if motion == "home":
        home = np.array(CHUDAN_RAD if scenario.initial_position_rad is None
                        else scenario.initial_position_rad)
        knots = np.array([home, home]).T
        return (PiecewisePolynomial.ZeroOrderHold([0.0, preroll_s + hold_s], knots), preroll_s,
                {})
    if motion in MOTIONS:
        plan = planned_strike(station, motion)
        traj = plan.trajectory
        start = traj.value(0.0).ravel()     # the planner's home (chudan)
        traj.shiftRight(preroll_s)
        pre = PiecewisePolynomial.ZeroOrderHold([0.0, preroll_s], np.array([start, start]).T)
        pre.ConcatenateInTime(traj)
        figures = dict(technique=motion, side=plan.side,
                       plan_contact_time_s=round(plan.contact_time_s, 3),
                       plan_duration_s=round(plan.duration_s, 3),
                       plan_ms=round(plan.figures["plan_ms"], 1),
                       plan_clearance_mm=round(plan.figures.get("path_clearance_m", math.nan)
                                               * 1e3, 2))
        return pre, preroll_s, figures
    raise ConfigError(f"unknown motion {motion!r}; valid motions: {list(MOTIONS)}")


def run(scenario: Scenario, *, motion: str = "home", hold_s: float = 1.0,
        realtime: bool = True) -> dict:
    """Build the station for `scenario`, play `motion`, return the run's figures."""
    station = make_station(scenario)
    ramp = getattr(scenario.servos, "soft_start_ramp_s", 0.0)
    traj, t_motion, plan_figures = motion_trajectory(station, motion, preroll_s=ramp + 0.3,
                                                     hold_s=hold_s)
    builder = DiagramBuilder()
    builder.AddSystem(station)
    source = builder.AddSystem(TrajectorySource(traj))
    builder.Connect(source.get_output_port(), station.GetInputPort("position"))
    period = getattr(scenario.servos, "period_s", 0.01)
    meas = builder.AddSystem(VectorLogSink(5, publish_period=period))
    builder.Connect(station.GetOutputPort("position_measured"), meas.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    if realtime:
        simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    t_end = traj.end_time() + 0.5
    wall = time.perf_counter()
    try:
        simulator.Initialize()
        simulator.AdvanceTo(t_end)
    finally:
        status = station.GetOutputPort("status").Eval(station.GetMyContextFromRoot(context))
        station.close()
    wall = time.perf_counter() - wall
    data = meas.FindLog(context)
    t, q = data.sample_times(), data.data()
    after = t >= t_motion
    q_des = np.array([traj.value(x).ravel() for x in t[after]]).T
    err = np.abs(q[:, after] - q_des) if after.any() else np.zeros((5, 1))
    # The same against the command two periods earlier: the bus answers with the
    # position from before the command, and the command is sent once a period.
    lag = 2 * period
    q_lag = np.array([traj.value(max(x - lag, 0.0)).ravel() for x in t[after]]).T
    err_lag = np.abs(q[:, after] - q_lag) if after.any() else np.zeros((5, 1))
    # How close each reading is to the command at some moment in the last
    # `max_delay` (the bus lag plus the real-time loop's jitter on a busy PC).
    max_delay = 3 * period
    delays = np.arange(0.0, max_delay + 1e-9, 0.002)
    if after.any():
        cand = np.stack([np.array([traj.value(max(x - dly, 0.0)).ravel() for x in t[after]]).T
                         for dly in delays])
        err_within = np.min(np.max(np.abs(cand - q[None, :, after]), axis=1), axis=0)
    else:
        err_within = np.zeros(1)
    return {
        "motion": motion,
        **plan_figures,
        "backend": status.backend,
        "mode": status.mode,
        "duration_s": round(t_end, 3),
        "wall_s": round(wall, 3),
        "max_tracking_error_deg": round(math.degrees(float(err.max())), 3),
        "median_tracking_error_deg": round(math.degrees(float(np.median(err))), 3),
        "max_error_after_lag_deg": round(math.degrees(float(err_lag.max())), 3),
        "lag_s": lag,
        "max_error_within_delay_deg": round(math.degrees(float(err_within.max())), 3),
        "max_delay_s": max_delay,
        "final_error_deg": round(math.degrees(float(np.max(np.abs(q[:, -1] - traj.value(
            traj.end_time()).ravel())))), 3),
        "rejected_commands": status.rejected_commands,
        "transactions": [h.transactions for h in status.health],
        "retries": [h.retries for h in status.health],
        "failures": [h.failures for h in status.health],
        "last_error": status.last_error,
    }
