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
camera sees decides each strike, and only a fresh frame (camera/status.py's
FrameGate between CameraToArm and the selector): a camera that stops
delivering holds the arm in chudan.

`make_bout` takes any scenario with a camera, the simulated or the real
station. `play_bout` runs it: in simulation as fast as it goes, judging every
strike with the station's hit monitor; on the real station (hardware in the
loop too) in real time, ending at a safe stop of the servos, timing each
strike from its camera frame to its first servo command (bout_watch.py), and
judging every strike from the mirror plant's geometry over the measured
motion (hits_geometry.py).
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
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from shunjun_drake.app.bout_watch import BoutWatch, RealTimeLag
from shunjun_drake.app.live_judge import LiveJudge, judges_live
from shunjun_drake.app.moving import add_tracking
from shunjun_drake.app.odds import calibration_uncertainty
from shunjun_drake.calibration import CameraToArm
from shunjun_drake.camera.config import NoCamera
from shunjun_drake.camera.status import FrameGate
from shunjun_drake.errors import ConfigError
from shunjun_drake.hits import ContactLog, StrikeOutcome, classify_strike, contacts_between
from shunjun_drake.hits_geometry import GeometryJudge, stopped_at_first_touch
from shunjun_drake.perception import TargetDetector
from shunjun_drake.planning.likelihood import PlanLikelihood
from shunjun_drake.planning.system import StrikePlanner
from shunjun_drake.rules import MatchRules
from shunjun_drake.runlog.record import log_bout, log_strikes
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.scenario import Scenario
from shunjun_drake.strategy import SelectorConfig, StrikeSelector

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
    # The selector's first look [s]: off the camera's ticks (multiples of its period), it
    # sees each frame as soon as it is made, not one period later.
    selector_offset_s: float = 0.0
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
    # A camera frame older than this is stale: no strike starts from it (camera/status.py) [s].
    max_frame_age_s: float = 0.5
    # Strikes are chosen only on a frame at most this old (None: max_frame_age_s) [s].
    decide_within_s: float | None = None
    # How the selector chooses (uniform, or most_likely: by each plan's hit probability).
    selector: SelectorConfig = field(default_factory=SelectorConfig)
    # Give every plan its hit probability (planning/probability.py; always with
    # most_likely) under the calibration's and the detector's uncertainty.
    hit_probability: bool = False
    # Track the targets across frames and aim where they will be at the contact, with a
    # commit point and an abort (app/moving.py); False: at what the newest frame shows.
    tracking: bool = False
    # The tracker's and the aim's options (tracking.TrackerOptions, planning.moving.LeadOptions;
    # None: their defaults).
    tracker: object = None
    lead: object = None
    # With a referee and an announcer, in simulation and on hardware in the loop: the hit
    # judge gives the referee each point as it is earned (app/live_judge.py), so the match
    # ends at the points that win as 止め does (on the real robot the operator's keys do).
    # False (a measurement bout that must run its referee script to the end): points are
    # only judged afterwards, and the decision does not stop the robot.
    judge_live: bool = True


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
    hit_probability: float = math.nan  # the plan's P(valid hit), if estimated
    interrupted: bool = False         # under way when the servos latched a safe stop
    aborted: bool = False             # given up before its commit point (planning/moving.py)
    lead: dict | None = None          # its aim at a moving target (planning/moving.py)


@dataclass
class BoutResult:
    strikes: list = field(default_factory=list)
    sim_s: float = 0.0
    wall_s: float = 0.0
    # The servos' and the camera's last status (ServoStatus, camera.status.FrameGateStatus).
    servo_status: object = None
    camera_status: object = None
    # On the real station: per strike, the frame it was chosen on and its first servo
    # command (bout_watch.StrikeTiming); the commanded angles' log (times, (5, N)).
    timings: list = field(default_factory=list)
    commanded: tuple | None = None
    # Real time the loop fell behind by and did not make up (RealTimeLag) [s].
    lag_dropped_s: float = 0.0
    # Servo readings the geometry judge left out as glitches (hits_geometry.py).
    reading_glitches: int = 0
    calls: list = field(default_factory=list)     # the Announcer's CallRecords, if any
    referee: object = None                         # the RefereeSystem's last status, if any
    commands: tuple = ()                           # (times, 5 x N) servo command, with a referee
    opponent_states: tuple | None = None           # (times, 8 x N) a moving opponent's joints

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
    gate: object = None
    # The real station's measured plant positions and commanded angles (VectorLogSinks).
    plant_log: object = None
    command_log: object = None
    announcer: object = None
    referee: object = None
    referee_log: object = None     # a VectorLogSink of the servo command, with a referee
    opponent_log: object = None    # a VectorLogSink of a moving opponent's joints, tracking


def make_bout(scenario: Scenario, calibration, robot, model, *, rules: MatchRules | None = None,
              options: BoutOptions | None = None, planner_options=None, meshcat=None,
              announcer=None, referee=None, observe=None, waypoints=None) -> Bout:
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
        observe: called as observe(builder, station) before the diagram is built, to
            add what watches it (the operator's status line), or None.
        waypoints: the planner's WaypointSet (its home is where each strike starts and
            ends: planning/stance.py), or None for the shipped one.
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
    gate = builder.AddNamedSystem("frame_gate", FrameGate(max_age_s=options.max_frame_age_s,
                                                         decide_within_s=options.decide_within_s))
    likely = options.selector.validate().choice == "most_likely"
    odds = calibration_uncertainty(calibration) if likely or options.hit_probability else None
    targets, opponent_log = to_arm.GetOutputPort("targets_A"), None
    if options.tracking:
        tracker, planner, opponent_log = add_tracking(
            builder, station, targets, model, planner_options=planner_options,
            tracker=options.tracker, lead=options.lead, uncertainty=odds, waypoints=waypoints)
        targets = tracker.GetOutputPort("targets_A")
    else:
        planner = builder.AddNamedSystem("strike_planner", StrikePlanner(
            model, waypoints=waypoints, options=planner_options, uncertainty=odds))
    selector = builder.AddNamedSystem("strike_selector", StrikeSelector(
        rules, seed=options.seed, period_s=options.selector_period_s, rest_s=options.rest_s,
        start_s=options.start_s, offset_s=options.selector_offset_s, config=options.selector,
        likelihood=PlanLikelihood(model, odds, waypoints=waypoints, options=planner_options)
        if likely else None))
    builder.Connect(station.GetOutputPort("camera_frame"), gate.GetInputPort("camera_frame"))
    builder.Connect(targets, gate.GetInputPort("targets"))
    builder.Connect(gate.GetOutputPort("targets"), selector.GetInputPort("targets_A"))
    builder.Connect(planner.GetOutputPort("busy"), selector.GetInputPort("busy"))
    request = selector.GetOutputPort("request")
    if announcer is not None:
        builder.AddNamedSystem("announcer", announcer)
        builder.Connect(request, announcer.GetInputPort("request"))
        builder.Connect(selector.GetOutputPort("history"), announcer.GetInputPort("history"))
        request = announcer.GetOutputPort("request")
    builder.Connect(request, planner.GetInputPort("request"))
    if options.seen_obstacles:
        builder.Connect(to_arm.GetOutputPort("obstacles_A"), planner.GetInputPort("obstacles_A"))
    position, referee_log = planner.GetOutputPort("position"), None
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
        builder.Connect(referee.GetOutputPort("halt"), station.GetInputPort("halt"))
        position = referee.GetOutputPort("position")
        referee_log = LogVectorOutput(position, builder, referee.period_s)
    builder.Connect(position, station.GetInputPort("position"))
    logs = {}
    if station.hardware:   # what the geometry judge and the limit check read afterwards
        period = scenario.servos.period_s
        for name, port, n in (("plant_log", "plant_state", 10),
                              ("command_log", "position_commanded", 5)):
            logs[name] = builder.AddNamedSystem(name, VectorLogSink(n, publish_period=period))
            builder.Connect(station.GetOutputPort(port), logs[name].get_input_port())
    log_bout(builder, station=station, detector=detector, to_arm=to_arm, selector=selector,
             planner=planner, calibration=calibration, robot=robot, options=options)
    if observe is not None:
        observe(builder, station)
    return Bout(builder.Build(), station, selector, planner, detector, gate, **logs,
                announcer=announcer, referee=referee, referee_log=referee_log,
                opponent_log=opponent_log)


def play_bout(bout: Bout, options: BoutOptions | None = None, *, progress=None,
              meshcat=None, during=None) -> BoutResult:
    """Run the bout and judge each strike from the contacts between its start and the next
    strike's start (on the real station in real time, judged from the mirror's geometry).

    `during(t, busy)`, when given, is called after each step of the loop (every half
    selector period) with the bout time and whether a strike is under way: a hook
    for what happens to the robot from outside (a fault injected, an operator).
    A strike under way when the servos latch a safe stop is marked interrupted.
    The referee's ``quit`` (the operator's key) ends the bout once its safe stop is done.
    """
    options = options or BoutOptions()
    hardware = bout.station.hardware
    simulator = Simulator(bout.diagram)
    context = simulator.get_mutable_context()
    watch = lag = None
    if hardware:
        lag = RealTimeLag()
        simulator.set_target_realtime_rate(1.0)
        watch = BoutWatch(bout, context)
        simulator.set_monitor(watch)
    strikes: dict[int, BoutStrike] = {}
    techniques = bout.selector.rules.techniques
    # The hit monitor keeps each pair's newest episodes: read at each strike's start.
    contact_log = ContactLog()

    def read_contacts():
        if not hardware:
            contact_log.add(bout.station.GetOutputPort("contacts").Eval(
                bout.station.GetMyContextFromRoot(context)))

    def record(t):
        sel = bout.selector.GetMyContextFromRoot(context)
        request = bout.selector.GetOutputPort("request").Eval(sel)
        status = bout.planner.GetOutputPort("plan_figures").Eval(
            bout.planner.GetMyContextFromRoot(context))
        if request.request_id > 0 and request.request_id not in strikes:
            read_contacts()
            history = bout.selector.GetOutputPort("history").Eval(sel)
            strikes[request.request_id] = BoutStrike(request.technique, history[-1].time_s,
                                                     list(request.target_A), False)
        if status.request_id in strikes and status.request_id > 0:
            s = strikes[status.request_id]
            if not s.planned and status.plan is not None and status.ok:
                s.planned = True
                s.lead = status.plan.figures.get("lead")
                s.plan_ms = status.plan.figures.get("plan_ms", math.nan)
                s.contact_time_s = status.start_time_s + status.plan.contact_time_s
                s.hit_probability = status.plan.figures.get("hit_probability", math.nan)
            elif not status.ok:
                s.message = status.message
            if s.planned and status.plan is not None and "aborted" in status.plan.figures:
                s.aborted, s.message = True, "aborted: the prediction moved before the commit point"

    live = None
    if options.judge_live and bout.referee is not None and bout.announcer is not None \
            and judges_live(bout.station):
        live = LiveJudge(bout, context, read_contacts=read_contacts, contact_log=contact_log)
    if meshcat is not None:
        meshcat.StartRecording()
    wall = time.perf_counter()
    t, step, busy = 0.0, options.selector_period_s / 2, False
    try:
        simulator.Initialize()
        if hardware:
            # The detector's first call loads its compiled kernels (a second or two): on
            # the first frame, while the servos soft-start, not on the first strike.
            bout.detector.GetOutputPort("targets_C").Eval(
                bout.detector.GetMyContextFromRoot(context))
            lag.check(simulator)
        wall = time.perf_counter()
        while t < options.duration_s and not (watch and watch.stopped):
            t = min(t + step, options.duration_s)
            simulator.AdvanceTo(t)
            if hardware:
                lag.check(simulator)
            record(t)
            if live is not None:
                live.step(t, strikes)
            if during is not None:
                during(t, bout.planner.GetOutputPort("busy").Eval(
                    bout.planner.GetMyContextFromRoot(context))[0] > 0.5)
            if bout.referee is not None and bout.referee.quit_done(
                    bout.referee.GetMyContextFromRoot(context)):
                log.info("the operator quit the bout at %.2f s", t)
                t += step
                simulator.AdvanceTo(t)          # the servos take the referee's free
                break
            done = {k for k in techniques
                    if sum(s.technique == k and s.planned and not s.aborted
                           for s in strikes.values())
                    >= options.each_technique}
            busy = bout.planner.GetOutputPort("busy").Eval(
                bout.planner.GetMyContextFromRoot(context))[0] > 0.5
            if options.each_technique and len(done) == len(techniques) and not busy:
                simulator.AdvanceTo(t + options.rest_s)      # the last strike's contacts
                t += options.rest_s
                break
        while busy and not (watch and watch.stopped):    # the strike under way finishes
            t += step
            simulator.AdvanceTo(t)
            busy = bout.planner.GetOutputPort("busy").Eval(
                bout.planner.GetMyContextFromRoot(context))[0] > 0.5
        t = context.get_time()
    finally:
        if hardware:
            bout.station.close()
    wall = time.perf_counter() - wall
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    station_context = bout.station.GetMyContextFromRoot(context)
    ordered = [strikes[k] for k in sorted(strikes)]
    starts = [s.start_s for s in ordered] + [math.inf]
    if hardware:
        judge = GeometryJudge.for_station(bout.station)
        plant_log = bout.plant_log.FindLog(context)
        contacts = judge.contacts(plant_log.sample_times(), plant_log.data().T)
        if judge.glitches:
            log.warning("the judge left out %d glitched reading(s) of the servos (a sample "
                        "away from both neighbours)", judge.glitches)
    else:
        read_contacts()
        contacts = contact_log.contacts()
    stop_s = watch.safe_stop.safe_stop_time_s if watch and watch.stopped else math.inf
    for s, t0, t1 in zip(ordered, starts[:-1], starts[1:]):
        if s.planned and not s.aborted:
            window = contacts_between(contacts, t0, t1)
            if hardware:      # the mirror's shinai is not stopped by the target (hits_geometry)
                window = stopped_at_first_touch(window)
            s.outcome = classify_strike(window, s.technique)
            if t0 <= stop_s < t1 and not s.outcome.valid:
                s.interrupted = True
                s.outcome.message += f"; interrupted by the servos' safe stop at t={stop_s:.3f} s"
        if progress:
            progress(s)
    log_strikes(ordered)
    result = BoutResult(ordered, t, wall,
                        bout.station.GetOutputPort("status").Eval(station_context),
                        bout.gate.GetOutputPort("camera_status").Eval(
                            bout.gate.GetMyContextFromRoot(context)))
    if hardware:
        result.timings = watch.timings()
        result.lag_dropped_s = lag.dropped_s
        result.reading_glitches = judge.glitches
        commands = bout.command_log.FindLog(context)
        result.commanded = (commands.sample_times(), commands.data())
    for system, port in ((bout.announcer, "calls"), (bout.referee, "referee")):
        if system is not None:
            value = system.GetOutputPort(port).Eval(system.GetMyContextFromRoot(context))
            setattr(result, port, value)
    if bout.opponent_log is not None:
        moved = bout.opponent_log.FindLog(context)
        result.opponent_states = (moved.sample_times().copy(), moved.data().copy())
    if bout.referee_log is not None:
        sent = bout.referee_log.FindLog(context)
        result.commands = (sent.sample_times().copy(), sent.data().copy())
    return result
