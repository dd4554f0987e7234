"""`shunjun run`: drive the robot from a scenario -- the real servos or the ICS emulator.

The station is built from the scenario (the shipped `real` by default;
`--port` and `--baud` override its `servos`), the servos soft-start into the
chudan guard, then the chosen motion plays in real time: `home` holds the
guard; `men`, `kote`, `do` or `tsuki` plays that strike as the StrikePlanner
plans it (constrained IK, wind-up, toppra, every limit and the swing's
clearance checked) in the controller's (calibrated) model, at the scenario's
opponent placement. The run ends with one JSON line: the plan's figures,
the final mode, tracking error (fresh readings only), the loop's rate,
transactions, retries and failures per servo (by cause), and when a safe
stop latched, its time and its latency after the newest good reply.
"""

import dataclasses
import logging
import math
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.camera.config import NoCamera
from shunjun_drake.errors import ConfigError
from shunjun_drake.robot import CHUDAN_RAD
from shunjun_drake.runlog.record import log_station
from shunjun_drake.servo_status import ServoStatus
from shunjun_drake.station.builder import Station, make_station
from shunjun_drake.station.scenario import Scenario

log = logging.getLogger(__name__)

MOTIONS = ("home", "men", "kote", "do", "tsuki")


def planned_strike(station: Station, technique: str, options=None):
    """The StrikePlan for `technique` at the station's opponent, in the station's controller
    model (the calibration's camera pose for the camera's collision box, when calibrated);
    `options` are the PlannerOptions (default: the planner's)."""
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
    warm_up(model, options=options)   # one-time costs first, so plan_ms is the plan's own
    return plan_strike(StrikeRequest(technique, [float(v) for v in target], "", 1), model=model,
                       options=options)


def motion_trajectory(station: Station, motion: str, *, preroll_s: float,
                      hold_s: float, planner_options=None) -> tuple[PiecewisePolynomial, float,
                                                                     dict]:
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
        plan = planned_strike(station, motion, planner_options)
        traj = plan.trajectory
        start = traj.value(0.0).ravel()     # the planner's home (chudan)
        traj.shiftRight(preroll_s)
        pre = PiecewisePolynomial.ZeroOrderHold([0.0, preroll_s], np.array([start, start]).T)
        pre.ConcatenateInTime(traj)
        figures = dict(technique=motion, side=plan.side,
                       plan_contact_time_s=round(plan.contact_time_s, 3),
                       plan_duration_s=round(plan.duration_s, 3),
                       plan_ms=round(plan.figures["plan_ms"], 1),
                       plan_contact_speed_m_s=round(plan.figures["contact_speed_m_s"], 3),
                       plan_clearance_mm=round(plan.figures.get("path_clearance_m", math.nan)
                                               * 1e3, 2))
        return pre, preroll_s, figures
    raise ConfigError(f"unknown motion {motion!r}; valid motions: {list(MOTIONS)}")


class Freshness(LeafSystem):
    """Which joints' readings are fresh: 1 where the servo answered the newest update.

    .. pydrake_system::

        name: Freshness
        input_ports:
        - status
        output_ports:
        - fresh

    ``status``: a ServoStatus; ``fresh`` (5): 1.0 where ``measured_time_s`` is
    the status's ``time_s``, else 0.0; all 1.0 when the status has no reading
    times (the simulation).
    """

    def __init__(self):
        super().__init__()
        self.DeclareAbstractInputPort("status", AbstractValue.Make(ServoStatus()))
        self.DeclareVectorOutputPort("fresh", 5, self._calc)

    def _calc(self, context, output):
        status = self.get_input_port().Eval(context)
        mt = status.measured_time_s
        output.SetFromVector(np.ones(5) if mt is None else
                             (np.asarray(mt) >= status.time_s - 1e-9).astype(float))


def _deg(x) -> float | None:
    """Radians -> degrees, rounded; None when there is nothing to measure (NaN)."""
    x = float(x)
    return None if math.isnan(x) else round(math.degrees(x), 3)


def run(scenario: Scenario, *, motion: str = "home", hold_s: float = 1.0,
        realtime: bool = True, planner_options=None) -> dict:
    """Build the station for `scenario`, play `motion`, return the run's figures.

    The run ends early when the servo interface latches a safe stop. Tracking
    figures use fresh readings only: a joint's reading is stale (and left out)
    when its servo did not answer the newest update, i.e. the status's
    ``measured_time_s`` for that joint is older than the update's ``time_s``;
    the figures are None when no fresh reading is left.

    The motions play open loop: the station is built without the scenario's camera
    (the shipped `real` names a RealSense, which need not be connected for them).
    """
    station = make_station(dataclasses.replace(scenario, camera=NoCamera()))
    ramp = getattr(scenario.servos, "soft_start_ramp_s", 0.0)
    traj, t_motion, plan_figures = motion_trajectory(station, motion, preroll_s=ramp + 0.3,
                                                     hold_s=hold_s,
                                                     planner_options=planner_options)
    builder = DiagramBuilder()
    builder.AddSystem(station)
    source = builder.AddSystem(TrajectorySource(traj))
    builder.Connect(source.get_output_port(), station.GetInputPort("position"))
    period = getattr(scenario.servos, "period_s", 0.01)
    log_station(builder, station, servo_period_s=period, motion=motion, plan=plan_figures)
    meas = builder.AddSystem(VectorLogSink(5, publish_period=period))
    builder.Connect(station.GetOutputPort("position_measured"), meas.get_input_port())
    freshness = builder.AddSystem(Freshness())
    builder.Connect(station.GetOutputPort("status"), freshness.get_input_port())
    fresh_log = builder.AddSystem(VectorLogSink(5, publish_period=period))
    builder.Connect(freshness.get_output_port(), fresh_log.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    if realtime:
        simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    station_context = station.GetMyContextFromRoot(context)
    status_port = station.GetOutputPort("status")

    previous_monitor = simulator.get_monitor()  # kept: a caller's own monitor still runs

    def monitor(root_context):
        """End the run at a safe stop."""
        if previous_monitor is not None:
            previous = previous_monitor(root_context)
            if previous.severity() != EventStatus.Severity.kDidNothing and \
                    previous.severity() != EventStatus.Severity.kSucceeded:
                return previous
        status = status_port.Eval(station_context)
        if status.safe_stop:
            return EventStatus.ReachedTermination(None, status.last_error)
        return EventStatus.DidNothing()

    simulator.set_monitor(monitor)
    t_end = traj.end_time() + 0.5
    wall = time.perf_counter()
    try:
        simulator.Initialize()
        simulator.AdvanceTo(t_end)
    finally:
        status = status_port.Eval(station_context)
        station.close()
    wall = time.perf_counter() - wall
    t_reached = context.get_time()
    data = meas.FindLog(context)
    t, q = data.sample_times(), data.data()
    ok = fresh_log.FindLog(context).data() > 0.5
    use = ok & (t >= t_motion)[None, :]      # (5, samples): fresh readings of the motion
    tx = t[use.any(axis=0)]

    def errors(delay: float = 0.0) -> np.ndarray:
        """|reading - command `delay` earlier| per (joint, sample); -inf where not used."""
        want = np.array([traj.value(max(x - delay, 0.0)).ravel() for x in t]).T
        return np.where(use, np.abs(q - want), -np.inf)

    def worst(e) -> float:
        m = float(e.max()) if e.size else -math.inf
        return m if m > -math.inf else math.nan

    err = errors()
    # The same against the command two periods earlier: the bus answers with the
    # position from before the command, and the command is sent once a period.
    lag = 2 * period
    err_lag = errors(lag)
    # How close each reading is to the command at some moment in the last
    # `max_delay` (the bus lag plus the real-time loop's jitter on a busy PC).
    max_delay = 3 * period
    within = np.min([errors(d).max(axis=0) for d in np.arange(0.0, max_delay + 1e-9, 0.002)],
                    axis=0)
    final = math.nan
    if t_reached >= t_end - 1e-9 and ok.size and ok[:, -1].all():
        final = float(np.max(np.abs(q[:, -1] - traj.value(traj.end_time()).ravel())))
    loop_rate = t_reached / period / wall if wall > 0 else math.nan
    target_rate = 1.0 / period
    min_frac = getattr(scenario.servos, "min_rate_fraction", 0.0)
    if realtime and min_frac > 0 and loop_rate < min_frac * target_rate:
        log.warning("the servo loop ran at %.1f Hz, below its %.0f Hz target: %.2f s of "
                    "motion took %.2f s", loop_rate, target_rate, t_reached, wall)
    n_used = int(use.sum())
    n_motion = int((t >= t_motion).sum()) * 5
    return {
        "motion": motion,
        **plan_figures,
        "backend": status.backend,
        "mode": status.mode,
        "completed": bool(t_reached >= t_end - 1e-9),
        "duration_s": round(t_end, 3),
        "ended_at_s": round(t_reached, 3),
        "wall_s": round(wall, 3),
        "loop_rate_hz": round(loop_rate, 1),
        "max_tracking_error_deg": _deg(worst(err)),
        "median_tracking_error_deg": _deg(np.median(err[use]) if use.any() else math.nan),
        "max_error_after_lag_deg": _deg(worst(err_lag)),
        "lag_s": lag,
        "max_error_within_delay_deg": _deg(worst(within)),
        "max_delay_s": max_delay,
        "final_error_deg": _deg(final),
        "fresh_readings": n_used,
        "stale_readings_excluded": n_motion - n_used,
        "readings_until_s": round(float(tx[-1]), 3) if tx.size else None,
        "rejected_commands": status.rejected_commands,
        "transactions": [h.transactions for h in status.health],
        "retries": [h.retries for h in status.health],
        "failures": [h.failures for h in status.health],
        "timeouts": [h.timeouts for h in status.health],
        "bad_replies": [h.bad_replies for h in status.health],
        "port_errors": [h.port_errors for h in status.health],
        "recent_miss_fraction": [round(h.recent_miss_fraction, 3) for h in status.health],
        "safe_stop_time_s": None if math.isnan(status.safe_stop_time_s)
        else round(status.safe_stop_time_s, 3),
        "safe_stop_latency_ms": None if math.isnan(status.safe_stop_latency_s)
        else round(status.safe_stop_latency_s * 1e3, 2),
        "last_error": status.last_error,
    }
