"""The whole robot in one Diagram, deciding and planning as it fights.

`make_bout` wires the systems the README draws::

    station.point_cloud_C -> TargetDetector -> CameraToArm -> StrikeSelector
        -> StrikePlanner -> station.position         (planner.busy -> selector.busy)
    TargetDetector.obstacles_C -> CameraToArm -> StrikePlanner.obstacles_A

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

from shunjun_drake.calibration import CameraToArm
from shunjun_drake.camera.config import NoCamera
from shunjun_drake.errors import ConfigError
from shunjun_drake.hits import StrikeOutcome, classify_strike, contacts_between
from shunjun_drake.perception import TargetDetector
from shunjun_drake.planning.system import StrikePlanner
from shunjun_drake.rules import MatchRules
from shunjun_drake.runlog.record import log_bout, log_strikes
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
    # Plan each swing clear of the obstacles the camera sees now too (detector
    # obstacles_C -> CameraToArm -> planner obstacles_A; how they meet the fitted
    # opponent model: PlannerOptions.seen_obstacles); False: the model alone.
    seen_obstacles: bool = True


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


def make_bout(scenario: Scenario, calibration, robot, model, *, rules: MatchRules | None = None,
              options: BoutOptions | None = None, planner_options=None, meshcat=None) -> Bout:
    """The robot as one diagram (see the module docstring).

    Args:
        scenario: the station's scenario; it needs a camera (!SimCamera in
            simulation), whose rate becomes options.camera_rate_hz.
        calibration: the camera-to-arm Calibration (targets into A, and the
            detector's removal of our own arm).
        robot: the controller's (calibrated) RobotParams.
        model: the PlanningModel, with the opponent's placement (from the look).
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
    to_arm = CameraToArm.AddToBuilder(
        builder, calibration, targets_C_port=detector.GetOutputPort("targets_C"),
        obstacles_C_port=detector.GetOutputPort("obstacles_C") if options.seen_obstacles else None)
    selector = builder.AddNamedSystem("strike_selector", StrikeSelector(
        rules, seed=options.seed, period_s=options.selector_period_s, rest_s=options.rest_s,
        start_s=options.start_s))
    planner = builder.AddNamedSystem("strike_planner", StrikePlanner(model,
                                                                     options=planner_options))
    builder.Connect(to_arm.GetOutputPort("targets_A"), selector.GetInputPort("targets_A"))
    builder.Connect(planner.GetOutputPort("busy"), selector.GetInputPort("busy"))
    builder.Connect(selector.GetOutputPort("request"), planner.GetInputPort("request"))
    if options.seen_obstacles:
        builder.Connect(to_arm.GetOutputPort("obstacles_A"), planner.GetInputPort("obstacles_A"))
    builder.Connect(planner.GetOutputPort("position"), station.GetInputPort("position"))
    log_bout(builder, station=station, detector=detector, to_arm=to_arm, selector=selector,
             planner=planner, calibration=calibration, robot=robot, options=options)
    return Bout(builder.Build(), station, selector, planner, detector)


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
    log_strikes(ordered)
    return BoutResult(ordered, t, wall)
