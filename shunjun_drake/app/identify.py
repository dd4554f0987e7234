"""`shunjun servo identify`: measure each servo's speed, acceleration and delay on the station.

The station is built from the scenario, so the same moves run on the real
servos, on the ICS emulator (the IcsServoInterface over a real pty and
pyserial) or on the simulated servos (SimServos and the MultibodyPlant): the
servos soft-start into home (the scenario's initial posture, chudan), then
servo_id's schedule plays, one joint at a time, every command checked against
the controller's joint limits by the servo interface as always. What each
update sent (``position_commanded``) and read back (``position_measured``,
fresh readings only: the status's ``measured_time_s``) is logged and fitted;
:func:`write_identified_robot` writes the robot YAML with the values and
their provenance.

On hardware the loop runs in real time and each reading is timed by the wall
clock (when its reply came), so a loop that falls behind real time on a busy
PC stretches the moves but does not bend the fit; a ``clock`` with
``follow(simulator)`` (an emulator's SteppedClock) instead makes emulated
servos move in simulation time, so that what they report does not depend on
how busy the machine is.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from shunjun_drake.camera.config import NoCamera
from shunjun_drake.errors import ServoTimeoutError
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.robot import (
    NUM_JOINTS,
    JointServoFit,
    RobotParams,
    ServoIdentification,
    save_robot_params,
)
from shunjun_drake.servo_id import METHOD, Experiment, Log, fit_experiment, identified_robot, plan_experiment
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.scenario import Scenario, controller_robot, validate_scenario

log = logging.getLogger(__name__)


class ScheduleSource(LeafSystem):
    """The experiment's commanded servo angles at the context's time.

    .. pydrake_system::

        name: ScheduleSource
        output_ports:
        - position
    """

    def __init__(self, experiment: Experiment):
        super().__init__()
        self._exp = experiment
        self.DeclareVectorOutputPort("position", NUM_JOINTS, self._calc,
                                     prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output: BasicVector):
        output.SetFromVector(self._exp.value(context.get_time()))


@dataclass
class Identification:
    """What one identification run measured."""
    experiment: Experiment
    log: Log
    fits: list[JointServoFit]
    provenance: ServoIdentification
    #: wall-clock time of the moves and of the fit [s]
    run_s: float
    fit_s: float


def _settle_s(scenario: Scenario) -> float:
    """Time before the first move: the soft start's ramp into home, then 0.5 s of rest."""
    return getattr(scenario.servos, "soft_start_ramp_s", 0.0) + 0.5


def run_identification(scenario: Scenario, *, joints=None, amplitude_rad: float = 0.5,
                       clock=None, realtime: bool = True, scenario_name: str = "") -> Identification:
    """Play the identification moves on `scenario`'s station and fit every joint.

    Bad requests (an unknown joint, an amplitude outside the limits) raise before the
    station is built. A safe stop of the servo interface ends the run with
    ServoTimeoutError naming its cause.
    """
    validate_scenario(scenario)
    hardware = isinstance(scenario.servos, IcsServos)
    robot = controller_robot(scenario)
    exp = plan_experiment(robot, scenario.initial_position_rad, joints=joints,
                          amplitude_rad=amplitude_rad, start_s=_settle_s(scenario))
    # The moves need no camera: a station without one, so a scenario's camera (absent,
    # or a device not plugged in) never stops identification.
    station = make_station(dataclasses.replace(scenario, camera=NoCamera()))
    builder = DiagramBuilder()
    builder.AddSystem(station)
    source = builder.AddSystem(ScheduleSource(exp))
    builder.Connect(source.get_output_port(), station.GetInputPort("position"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    if clock is not None:
        clock.follow(simulator)
    elif hardware and realtime:
        simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    sctx = station.GetMyContextFromRoot(context)
    ports = [station.GetOutputPort(n) for n in ("position_commanded", "position_measured",
                                                 "status")]
    period = scenario.servos.period_s if hardware else scenario.servos.time_step_s
    n = int(math.ceil(exp.duration_s / period)) + 1
    t = np.arange(n) * period
    cmd, meas, fresh = np.zeros((n, 5)), np.zeros((n, 5)), np.ones((n, 5), dtype=bool)
    # Servos on the wall clock (the real ones, an emulator in another process): each
    # transaction's time is its good reply's (ServoHealth.last_good_s, perf_counter).
    wall_clock = hardware and clock is None
    servo_t = np.zeros((n, 5)) if wall_clock else None
    wall = time.perf_counter()
    try:
        simulator.Initialize()
        for k in range(n):
            simulator.AdvanceTo(t[k] + 0.5 * period)   # the update at t[k] is done
            cmd[k], meas[k] = ports[0].Eval(sctx), ports[1].Eval(sctx)
            status = ports[2].Eval(sctx)
            if status.safe_stop:
                raise ServoTimeoutError(f"identification stopped at {t[k]:.2f} s: {status.last_error}")
            if status.measured_time_s is not None:
                fresh[k] = np.asarray(status.measured_time_s) >= t[k] - 1e-9
            if wall_clock:
                servo_t[k] = [h.last_good_s - wall for h in status.health]
    finally:
        station.close()
    run_s = time.perf_counter() - wall
    # A discrete plant's state after its update at t[k] is the arm at t[k] + period.
    data = Log(t, cmd, meas, fresh, servo_t=servo_t,
               measured_lag_s=0.0 if hardware else period)
    ids = list(scenario.servos.ids) if hardware else None
    wall = time.perf_counter()
    fits = fit_experiment(exp, data, robot, ids)
    fit_s = time.perf_counter() - wall
    provenance = ServoIdentification(
        date=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        backend="ics" if hardware else "sim",
        port=scenario.servos.port if hardware else "", scenario=scenario_name,
        method=METHOD, amplitude_rad=float(amplitude_rad), joints=fits)
    return Identification(exp, data, fits, provenance, run_s, fit_s)


def write_identified_robot(robot: RobotParams, result: Identification, path) -> RobotParams:
    """Write `robot` with the identified limits and provenance to `path` (atomically)."""
    out = identified_robot(robot, result.fits, result.provenance)
    save_robot_params(out, Path(path))
    return out
