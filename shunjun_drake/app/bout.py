"""The whole robot in one Diagram, deciding and planning as it fights.

`make_bout` wires the systems the README draws::

    station.point_cloud_C -> TargetDetector -> CameraToArm -> StrikeSelector
        -> StrikePlanner -> station.position         (planner.busy -> selector.busy)

The camera renders at its own rate; whenever the arm has been back in chudan
for the selector's rest, the selector picks a technique the ROBO-剣 rules allow
among the targets seen *now* (through the calibration), and the planner plans
it there (constrained IK, wind-up, toppra, checks) in the model of the
opponent's body that the look fitted. Nothing is planned ahead: what the
camera sees decides each strike. `play_bout` runs it in simulation and judges
every strike with the station's hit monitor.

`make_bout` takes any scenario with a camera, so the same wiring can be built on
`IcsServos` with replayed frames; `play_bout` judges hits with the simulated
station's hit monitor and is simulation only. Only simulation is tested here.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field

from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from shunjun_drake.calibration import CameraToArm
from shunjun_drake.camera.config import NoCamera
from shunjun_drake.errors import ConfigError
from shunjun_drake.hits import StrikeOutcome, classify_strike, contacts_between
from shunjun_drake.perception import TargetDetector
from shunjun_drake.planning.system import StrikePlanner
from shunjun_drake.rules import MatchRules
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.scenario import Scenario
from shunjun_drake.strategy import StrikeSelector

log = logging.getLogger(__name__)


@dataclass
class BoutOptions:
    """How the bout is fought (SI units)."""
    # Simulated length of the bout [s].
    duration_s: float = 12.0
    # Camera frame rate during the bout [Hz] (the selector looks every selector_period_s,
    # after rest_s in chudan, so the frame it uses shows the arm back in chudan).
    camera_rate_hz: float = 5.0
    selector_period_s: float = 0.1
    # Back in chudan this long before the next choice (the servos settle, a fresh frame).
    rest_s: float = 0.3
    # No strike before this (the first frame) [s].
    start_s: float = 0.3
    # Seed of the selector's random choices.
    seed: int = 0
    # Stop once every technique has been struck this many times (0: fight to the end).
    each_technique: int = 1


@dataclass
class BoutStrike:
    technique: str
    start_s: float                   # when the selector asked for it [s]
    target_A: list                   # where the camera saw the target [m]
    planned: bool
    message: str = ""
    outcome: StrikeOutcome | None = None
    plan_ms: float = math.nan
    contact_time_s: float = math.nan  # planned contact, bout time [s]


@dataclass
class BoutResult:
    strikes: list = field(default_factory=list)
    sim_s: float = 0.0
    wall_s: float = 0.0
    calls: list = field(default_factory=list)     # the Announcer's CallRecords, if any
    referee: object = None                         # the RefereeSystem's last status, if any
    commands: tuple = ()                           # (times, 5 x N) servo command, with a referee

    @property
    def valid_hits(self) -> int:
        return sum(1 for s in self.strikes if s.outcome and s.outcome.result == "valid_hit")


@dataclass
class Bout:
    """The built diagram and the systems a caller reads."""
    diagram: object
    station: object
    selector: StrikeSelector
    planner: object
    detector: object
    announcer: object = None
    referee: object = None
    command_log: object = None     # a VectorLogSink of the servo command, with a referee


def make_bout(scenario: Scenario, calibration, robot, model, *, rules: MatchRules | None = None,
              options: BoutOptions | None = None, planner_options=None, meshcat=None,
              announcer=None, referee=None) -> Bout:
    """The robot as one diagram (see the module docstring).

    Args:
        scenario: the station's scenario; it needs a camera (!SimCamera in
            simulation), whose rate becomes options.camera_rate_hz.
        calibration: the camera-to-arm Calibration (targets into A, and the
            detector's removal of our own arm).
        robot: the controller's (calibrated) RobotParams.
        model: the PlanningModel, with the opponent's placement (from the look).
        announcer: a match.Announcer between the selector and the planner (each
            strike called before it goes on), or None.
        referee: a match.RefereeSystem between the planner and the servos (はじめ,
            待て, 止め gate the selector and the command), or None.
    """
    options = options or BoutOptions()
    if isinstance(scenario.camera, NoCamera):
        raise ConfigError("a bout decides from what the camera sees; the scenario has "
                          "`camera: !NoCamera {}` -- use !SimCamera {} (or a device/replay)")
    camera = scenario.camera
    if hasattr(camera, "rate_hz"):
        camera = dataclasses.replace(camera, rate_hz=options.camera_rate_hz)
    scenario = dataclasses.replace(scenario, camera=camera, calibration_marker=False)
    builder = DiagramBuilder()
    station = builder.AddSystem(make_station(scenario, meshcat=meshcat))
    T = calibration.transform()
    X_AC = RigidTransform(RotationMatrix(T.R.T), T.camera_position_A())
    detector = TargetDetector.AddToBuilder(builder, station, robot=robot, X_AC=X_AC)
    to_arm = CameraToArm.AddToBuilder(builder, calibration,
                                      targets_C_port=detector.GetOutputPort("targets_C"))
    selector = builder.AddNamedSystem("strike_selector", StrikeSelector(
        rules, seed=options.seed, period_s=options.selector_period_s, rest_s=options.rest_s,
        start_s=options.start_s))
    planner = builder.AddNamedSystem("strike_planner", StrikePlanner(model,
                                                                     options=planner_options))
    builder.Connect(to_arm.GetOutputPort("targets_A"), selector.GetInputPort("targets_A"))
    builder.Connect(planner.GetOutputPort("busy"), selector.GetInputPort("busy"))
    request = selector.GetOutputPort("request")
    if announcer is not None:
        builder.AddNamedSystem("announcer", announcer)
        builder.Connect(request, announcer.GetInputPort("request"))
        builder.Connect(selector.GetOutputPort("history"), announcer.GetInputPort("history"))
        request = announcer.GetOutputPort("request")
    builder.Connect(request, planner.GetInputPort("request"))
    position, log_sink = planner.GetOutputPort("position"), None
    if referee is not None:
        builder.AddNamedSystem("referee", referee)
        for name in ("position", "plan_figures", "busy"):
            builder.Connect(planner.GetOutputPort(name), referee.GetInputPort(name))
        builder.Connect(station.GetOutputPort("position_measured"),
                        referee.GetInputPort("position_measured"))
        builder.Connect(station.GetOutputPort("status"), referee.GetInputPort("servo_status"))
        builder.Connect(referee.GetOutputPort("enable"), selector.GetInputPort("enable"))
        builder.Connect(referee.GetOutputPort("debug"), selector.GetInputPort("debug"))
        builder.Connect(referee.GetOutputPort("free"), station.GetInputPort("free"))
        position = referee.GetOutputPort("position")
        log_sink = LogVectorOutput(position, builder, referee.period_s)
    builder.Connect(position, station.GetInputPort("position"))
    return Bout(builder.Build(), station, selector, planner, detector, announcer, referee,
                log_sink)


def play_bout(bout: Bout, options: BoutOptions | None = None, *, progress=None,
              meshcat=None) -> BoutResult:
    """Simulate the bout and judge each strike from the contacts between its start and
    the next strike's start."""
    options = options or BoutOptions()
    simulator = Simulator(bout.diagram)
    context = simulator.get_mutable_context()
    strikes: dict[int, BoutStrike] = {}
    techniques = bout.selector.rules.techniques

    def record(t):
        sel = bout.selector.GetMyContextFromRoot(context)
        request = bout.selector.GetOutputPort("request").Eval(sel)
        status = bout.planner.GetOutputPort("plan_figures").Eval(
            bout.planner.GetMyContextFromRoot(context))
        if request.request_id > 0 and request.request_id not in strikes:
            history = bout.selector.GetOutputPort("history").Eval(sel)
            strikes[request.request_id] = BoutStrike(request.technique, history[-1].time_s,
                                                     list(request.target_A), False)
        if status.request_id in strikes and status.request_id > 0:
            s = strikes[status.request_id]
            if not s.planned and status.plan is not None and status.ok:
                s.planned = True
                s.plan_ms = status.plan.figures.get("plan_ms", math.nan)
                s.contact_time_s = status.start_time_s + status.plan.contact_time_s
            elif not status.ok:
                s.message = status.message

    if meshcat is not None:
        meshcat.StartRecording()
    simulator.Initialize()
    wall = time.perf_counter()
    t, step = 0.0, options.selector_period_s / 2
    while t < options.duration_s:
        t = min(t + step, options.duration_s)
        simulator.AdvanceTo(t)
        record(t)
        done = {k for k in techniques
                if sum(s.technique == k and s.planned for s in strikes.values())
                >= options.each_technique}
        busy = bout.planner.GetOutputPort("busy").Eval(
            bout.planner.GetMyContextFromRoot(context))[0] > 0.5
        if options.each_technique and len(done) == len(techniques) and not busy:
            simulator.AdvanceTo(t + options.rest_s)      # the last strike's contacts
            t += options.rest_s
            break
    wall = time.perf_counter() - wall
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    contacts = list(bout.station.GetOutputPort("contacts").Eval(
        bout.station.GetMyContextFromRoot(context)))
    ordered = [strikes[k] for k in sorted(strikes)]
    starts = [s.start_s for s in ordered] + [math.inf]
    for s, t0, t1 in zip(ordered, starts[:-1], starts[1:]):
        if s.planned:
            s.outcome = classify_strike(contacts_between(contacts, t0, t1), s.technique)
        if progress:
            progress(s)
    result = BoutResult(ordered, t, wall)
    for system, port in ((bout.announcer, "calls"), (bout.referee, "referee")):
        if system is not None:
            value = system.GetOutputPort(port).Eval(system.GetMyContextFromRoot(context))
            setattr(result, port, value)
    if bout.command_log is not None:
        log = bout.command_log.FindLog(context)
        result.commands = (log.sample_times().copy(), log.data().copy())
    return result
