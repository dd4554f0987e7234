"""The whole robot in simulation: calibrate, look, locate the opponent, strike under the rules.

What `shunjun demo` runs, step by step, as the seed's robot did it:

1. **Calibrate** -- drive the simulated arm (the seed's measured robot) through
   generated poses with the marker on the shinai tip, measure the marker with
   the simulated ToF camera and the TargetDetector, solve the 15 parameters
   starting from the ruler model.
2. **Look** -- raise the arm out of the camera's view, take one frame, detect
   the targets, map them into the arm frame with the calibration.
3. **Locate** -- fit the opponent model's placement (distance, sideways,
   height, turn) to the detected targets, so the planner can keep clear of
   the opponent's body, arm, shinai and tsuba.
4. **Strike** -- choose each next technique under the ROBO-剣 timing rules from
   the targets seen, plan it with constrained IK and toppra in the calibrated
   model, and play the whole match open loop on the simulated servos; the
   hit monitor judges each strike.

Everything the controller uses comes from its own sensing and calibration; the
simulation's truth is used only to score it.
"""

import dataclasses
import logging
import math
import statistics
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.trajectories import PiecewisePolynomial
from scipy.optimize import least_squares

from shunjun_drake import scene
from shunjun_drake.app.bout import BoutOptions, make_bout, play_bout
from shunjun_drake.app.collect import collect_samples
from shunjun_drake.calibration import (
    ModelParameters,
    SolveOptions,
    calibration_from_result,
    samples_to_arrays,
    save_calibration,
    solve_calibration,
    target_to_arm,
)
from shunjun_drake.calibration.io import apply_calibration
from shunjun_drake.calibration.model import predict
from shunjun_drake.calibration.solver import MIN_SAMPLES
from shunjun_drake.camera.config import NoCamera, SimCamera
from shunjun_drake.errors import CalibrationError, ConfigError
from shunjun_drake.hits import ContactLog, StrikeOutcome, classify_strike, contacts_between
from shunjun_drake.perception import DetectorConfig, detect_targets
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import try_plan_strike, warm_up
from shunjun_drake.planning.strike import PlannerOptions, StrikeRequest, Unreachable
from shunjun_drake.robot import CHUDAN_RAD, RobotParams, resolve_robot
from shunjun_drake.rules import TARGET_KINDS, TECHNIQUE_TARGET, Attack, MatchRules, allowed_techniques
from shunjun_drake.runlog.record import log_planned_strike, log_station_frame, log_strikes
from shunjun_drake.scene.placement import CameraPose, target_centre_A
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.playback import station_playing
from shunjun_drake.station.scenario import Scenario, controller_robot

log = logging.getLogger(__name__)

#: The arm straight up, out of the camera's view, for the look (servo angles).
LOOK_RAD = [1.55, 0.0, 0.0, 0.0, 0.0]


# --------------------------------------------------------------------------
# 1. Calibrate
@dataclass
class CalibrationStep:
    calibration: object            # calibration.Calibration
    robot: RobotParams             # the controller's calibrated model
    samples: int
    initial_mean_mm: float         # ruler model with S R = I, t = 0 (the seed's start)
    mean_mm: float
    rms_mm: float
    holdout_rms_mm: float
    wall_s: float
    path: Path


#: What the calibration step leaves in its folder.
CALIBRATION_FILES = ("calibration_samples.jsonl", "calibration.yaml")


def calibrate_in_sim(scenario: Scenario, workdir: Path, *, poses: int = 50,
                     progress=None, overwrite: bool = False) -> CalibrationStep:
    """Collect `poses` marker samples on the simulated station and solve the calibration.

    Files an earlier run left in `workdir` (CALIBRATION_FILES) are replaced only
    with `overwrite`.

    Raises:
        ConfigError: `workdir` holds an earlier run's files and not `overwrite`.
        CalibrationError: fewer than the solve's MIN_SAMPLES samples (a pose that does
            not settle, or whose marker is not seen, is skipped).
    """
    t0 = time.perf_counter()
    robot = controller_robot(scenario)
    samples_path, calibration_path = (workdir / name for name in CALIBRATION_FILES)
    earlier = [p.name for p in (samples_path, calibration_path) if p.exists()]
    if earlier and not overwrite:
        raise ConfigError(f"{workdir} holds {' and '.join(earlier)} from an earlier run; "
                          f"choose another folder or replace them (`shunjun demo --force`)")
    samples = collect_samples("demo", str(samples_path), n=poses, scenario=scenario,
                              progress=progress, overwrite=overwrite)
    if len(samples) < MIN_SAMPLES:
        raise CalibrationError(f"{poses} poses gave {len(samples)} samples (a pose that does "
                               f"not settle or whose marker is not seen is skipped); the "
                               f"calibration needs at least {MIN_SAMPLES}: use more poses")
    result = solve_calibration(samples, robot=robot, options=SolveOptions(robust="cauchy"))
    calib = calibration_from_result(result, robot, samples_file=samples_path)
    path = save_calibration(calib, calibration_path)
    q, m = samples_to_arrays(samples)
    seed_start = ModelParameters.from_robot(robot).to_vector()
    initial = float(np.linalg.norm(predict(seed_start, q) - m, axis=1).mean())
    return CalibrationStep(calib, apply_calibration(robot, calib), len(samples),
                           initial * 1e3, result.mean_residual_m * 1e3,
                           result.rms_residual_m * 1e3,
                           (result.holdout_rms_m or math.nan) * 1e3,
                           time.perf_counter() - t0, path)


def camera_pose_from(calibration) -> CameraPose:
    """The camera mount as the calibration sees it (for the planner's collision model)."""
    T = calibration.transform()
    rpy = RollPitchYaw(RotationMatrix(T.R.T)).vector()
    return CameraPose(xyz_m=[float(v) for v in T.camera_position_A()],
                      rpy_deg=[float(v) for v in np.degrees(rpy)],
                      scale=[float(v) for v in T.scale])


# --------------------------------------------------------------------------
# 2. Look
@dataclass
class LookStep:
    targets_A: dict                 # kind -> ArmTarget (position_A in the calibrated frame)
    error_mm: dict                  # kind -> |detected - true centre| in A [mm]
    detect_ms: float
    missed: list


def look_simulator(scenario: Scenario):
    """(station, simulator, context) of `scenario` with the arm held raised (LOOK_RAD) and
    no calibration marker: what a look or a survey sees the opponent from."""
    s = dataclasses.replace(scenario, initial_position_rad=list(LOOK_RAD),
                            calibration_marker=False)
    station = make_station(s)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    station.GetInputPort("position").FixValue(context, np.array(LOOK_RAD))
    simulator.Initialize()
    return station, simulator, context


def look(scenario: Scenario, cal: CalibrationStep) -> LookStep:
    """One camera frame with the arm raised; targets in A through the calibration."""
    station, simulator, context = look_simulator(scenario)
    simulator.AdvanceTo(0.05)
    cloud = station.GetOutputPort("point_cloud_C").Eval(context)
    q = station.GetOutputPort("position_measured").Eval(context)
    T = cal.calibration.transform()
    X_AC = RigidTransform(RotationMatrix(T.R.T), T.camera_position_A())
    config = DetectorConfig()
    found = detect_targets(cloud, config, robot=cal.robot, q=q, X_AC=X_AC)
    log_station_frame(station, context, source="look", config=config, robot=cal.robot,
                      calibration=cal.calibration)
    t0 = time.perf_counter()  # timed on a second pass: the first includes one-off set-up
    found = detect_targets(cloud, config, robot=cal.robot, q=q, X_AC=X_AC)
    detect_ms = (time.perf_counter() - t0) * 1e3
    targets = {}
    for t in found:  # the strongest detection of each kind
        if t.kind in TARGET_KINDS and (t.kind not in targets or
                                             t.point_count > targets[t.kind].point_count):
            targets[t.kind] = target_to_arm(t, T)
    errors = {k: float(np.linalg.norm(v.position_A - target_centre_A(k, scenario.opponent)))
              * 1e3 for k, v in targets.items()}
    missed = [k for k in TARGET_KINDS if k not in targets]
    return LookStep(targets, errors, detect_ms, missed)


# --------------------------------------------------------------------------
# 3. Locate
def fit_opponent(targets_A: dict, prior: scene.OpponentPlacement | None = None
                 ) -> scene.OpponentPlacement:
    """The opponent placement whose model targets best match the detected ones.

    Least squares over (distance, sideways, height, turn) with a weak pull
    toward `prior` (the rules' 50 cm, facing us), so two or even one target
    still give a sensible answer.
    """
    prior = prior or scene.OpponentPlacement()
    model_O = scene.opponent_target_centres_O()
    kinds = [k for k in targets_A if k in model_O]
    if not kinds:
        return prior
    p_W = np.array([scene.X_WA @ np.asarray(targets_A[k].position_A) for k in kinds])
    p_O = np.array([model_O[k] for k in kinds])
    x0 = np.array([prior.distance_m, prior.lateral_m, prior.height_m, prior.yaw_deg])
    weak = np.array([0.3, 0.3, 0.3, 30.0])  # prior scale: 30 cm, 30 deg

    def residual(x):
        X = scene.OpponentPlacement(*x).X_WO()
        return np.concatenate([(np.array([X @ p for p in p_O]) - p_W).ravel(),
                               0.01 * (x - x0) / weak])

    x = least_squares(residual, x0).x
    return scene.OpponentPlacement(float(x[0]), float(x[1]), float(x[2]), float(x[3]))


# --------------------------------------------------------------------------
# 4. Strike
@dataclass
class StrikeRow:
    technique: str
    start_s: float
    plan_ms: float
    planned_contact_s: float
    outcome: StrikeOutcome | None = None
    unreachable: str = ""


@dataclass
class MatchResult:
    rows: list = field(default_factory=list)
    duration_s: float = 0.0
    sim_wall_s: float = 0.0


def _rounded(x: float, digits: int) -> float | None:
    """x rounded, or None when it is NaN (nothing measured)."""
    return None if math.isnan(x) else round(x, digits)


def sensing_margins(margin_m: float, dwell_s: float = 0.08,
                    contact_speed_m_s: float | None = None) -> "PlannerOptions":
    """Planner options that allow for `margin_m` of sensing and calibration error.

    The planner's defaults suit exactly known targets (3 mm deep, 1 mm path
    clearance); a target located by the camera through the calibration is a
    few mm off, so aim deeper and keep the swing further from the obstacles.
    The strike posture's own clearance stays the planner's (the kote sits
    between the opponent's tsuba and forearm: more would leave no posture).
    The posture is held `dwell_s` on the target: servos at their limits lag
    the time-optimal swing by a few mm at the reversal, and a longer press
    lets them arrive. `contact_speed_m_s` replaces the planner's contact speed.
    """
    base = PlannerOptions()
    if contact_speed_m_s is not None:
        base = dataclasses.replace(base, contact_speed_m_s=contact_speed_m_s)
    return dataclasses.replace(
        base, path_clearance_m=max(base.path_clearance_m, margin_m),
        dwell_s=max(base.dwell_s, dwell_s),
        ik=dataclasses.replace(base.ik, depth_m=max(base.ik.depth_m, margin_m + 0.003),
                               depth_tolerance_m=max(base.ik.depth_tolerance_m, 0.002)))


def plan_match(model, targets_A: dict, techniques, rules: MatchRules, *,
               rest_s: float = 0.3, rng=None, options=None) -> tuple[list, PiecewisePolynomial]:
    """Strike every technique whose target was seen once, in an order the rules allow.

    Returns (rows, the whole match as one servo-angle trajectory from chudan).
    """
    rng = rng or np.random.default_rng(0)
    home = np.array(CHUDAN_RAD)
    pieces = [PiecewisePolynomial.ZeroOrderHold([0.0, rest_s], np.array([home, home]).T)]
    t = rest_s
    history, rows, previous = [], [], {}
    remaining = [k for k in techniques if TECHNIQUE_TARGET[k] in targets_A]
    while remaining:
        allowed = [k for k in allowed_techniques(history, t, rules) if k in remaining]
        if not allowed:  # wait in chudan until the rules allow one
            wait = 0.1
            pieces.append(PiecewisePolynomial.ZeroOrderHold([t, t + wait],
                                                            np.array([home, home]).T))
            t += wait
            continue
        technique = allowed[int(rng.integers(len(allowed)))]
        remaining.remove(technique)
        target = targets_A[TECHNIQUE_TARGET[technique]]
        request = StrikeRequest(technique=technique,
                                target_A=[float(v) for v in target.position_A],
                                request_id=len(rows) + 1)
        t0 = time.perf_counter()
        out = try_plan_strike(request, model=model, previous=previous, options=options)
        plan_ms = (time.perf_counter() - t0) * 1e3
        log_planned_strike(t, request, out, history=history, allowed=allowed, seen=targets_A)
        if isinstance(out, Unreachable):
            rows.append(StrikeRow(technique, t, plan_ms, math.nan, unreachable=out.message))
            continue
        previous[(technique, out.side)] = out.postures_servo[2]
        traj = out.trajectory
        traj.shiftRight(t)
        pieces.append(traj)
        rows.append(StrikeRow(technique, t, plan_ms, t + out.contact_time_s))
        history.append(Attack(technique, t))
        t = traj.end_time()
        pieces.append(PiecewisePolynomial.ZeroOrderHold([t, t + rest_s],
                                                        np.array([home, home]).T))
        t += rest_s
    whole = pieces[0]
    for p in pieces[1:]:
        whole.ConcatenateInTime(p)
    return rows, whole


def play_match(scenario: Scenario, rows: list, trajectory: PiecewisePolynomial, *,
               meshcat=None) -> MatchResult:
    """Play the match on the simulated servos (true robot) and judge every strike."""
    s = dataclasses.replace(scenario, camera=NoCamera(), calibration_marker=False)
    diagram, station = station_playing(s, trajectory, meshcat=meshcat, log_segment="match")
    simulator = Simulator(diagram)
    if meshcat is not None:
        meshcat.StartRecording()
    simulator.Initialize()
    starts = [r.start_s for r in rows if not r.unreachable] + [math.inf]
    # The hit monitor keeps each pair's newest episodes: read at each strike's start.
    contact_log = ContactLog()
    monitor = station.GetOutputPort("contacts")
    wall = time.perf_counter()
    for t in starts[1:-1] + [trajectory.end_time()]:
        simulator.AdvanceTo(max(t, simulator.get_context().get_time()))
        contact_log.add(monitor.Eval(station.GetMyContextFromRoot(simulator.get_context())))
    wall = time.perf_counter() - wall
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    contacts = contact_log.contacts()
    k = 0
    for r in rows:
        if r.unreachable:
            continue
        window = contacts_between(contacts, starts[k], starts[k + 1])
        r.outcome = classify_strike(window, r.technique)
        k += 1
    log_strikes(rows, segment="match")
    return MatchResult(rows, trajectory.end_time(), wall)


def play_closed_loop(scenario: Scenario, cal: CalibrationStep, model, rules: MatchRules, *,
                     seed: int = 0, planner_options=None, meshcat=None) -> MatchResult:
    """Fight the bout closed loop (bout.py) until every technique was struck once."""
    options = BoutOptions(seed=seed, duration_s=6.0 * len(rules.techniques) + 3.0)
    bout = make_bout(scenario, cal.calibration, cal.robot, model, rules=rules, options=options,
                     planner_options=planner_options, meshcat=meshcat)
    result = play_bout(bout, options, meshcat=meshcat)
    rows = [StrikeRow(s.technique, s.start_s, s.plan_ms, s.contact_time_s, s.outcome,
                      "" if s.planned else (s.message or "not planned"))
            for s in result.strikes]
    return MatchResult(rows, result.sim_s, result.wall_s)


@dataclass
class DemoOptions:
    """What the demo does."""
    # Calibration poses (the seed used about 50).
    poses: int = 50
    # Techniques to strike, each once (tsuki goes to the men).
    techniques: list = field(default_factory=lambda: ["men", "kote", "do", "tsuki"])
    # Seed of the strategy's random choices.
    seed: int = 0
    # Sensing and calibration error the strikes allow for [m] (aim deeper, keep clear).
    margin_m: float = 0.0
    # Fight closed loop (bout.py: the whole robot in one diagram, each strike chosen from
    # what the camera sees then and planned then), each technique once; else plan the
    # match from the look and play it open loop.
    closed_loop: bool = False
    # Replace the samples and calibration an earlier run left in the work folder.
    overwrite: bool = False
    # The strikes' contact speed (PlannerOptions.contact_speed_m_s) [m/s].
    contact_speed_m_s: float = PlannerOptions.contact_speed_m_s


def run_match_demo(scenario: Scenario, *, options: DemoOptions | None = None, meshcat=None,
                   workdir: Path | None = None, progress=None) -> dict:
    """Calibrate, look, locate, strike; return the figures."""
    options = options or DemoOptions()
    if isinstance(scenario.camera, NoCamera):
        scenario = dataclasses.replace(scenario, camera=SimCamera())
    say = progress or (lambda msg: log.info(msg))
    t_all = time.perf_counter()
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="shunjun_demo_")
        workdir = Path(tmp.name)
    workdir.mkdir(parents=True, exist_ok=True)

    say(f"1/4 calibrating: {options.poses} poses with the marker on the shinai tip")
    cal = calibrate_in_sim(scenario, workdir, poses=options.poses, overwrite=options.overwrite,
                           progress=lambda i, n, msg: say(f"    [{i}/{n}] {msg}")
                           if i % 10 == 0 or i == n else None)
    say(f"    mean residual {cal.initial_mean_mm:.0f} mm -> {cal.mean_mm:.2f} mm "
        f"({cal.samples} samples)")

    say("2/4 looking: one frame with the arm raised")
    seen = look(scenario, cal)
    say("    seen: " + ", ".join(f"{k} ({seen.error_mm[k]:.1f} mm off)" for k in seen.targets_A)
        + (f"; missed {seen.missed}" if seen.missed else ""))

    say("3/4 locating the opponent")
    placement = fit_opponent(seen.targets_A)
    truth = scenario.opponent
    say(f"    {placement.distance_m:.3f} m away, {placement.lateral_m * 100:+.1f} cm sideways, "
        f"turned {placement.yaw_deg:+.1f} deg (truth {truth.distance_m:.3f} m, "
        f"{truth.lateral_m * 100:+.1f} cm, {truth.yaw_deg:+.1f} deg)")
    model = PlanningModel(cal.robot, opponent=placement,
                          camera_pose=camera_pose_from(cal.calibration))
    planner_options = sensing_margins(options.margin_m,
                                      contact_speed_m_s=options.contact_speed_m_s)
    say(f"    planner ready (first plan's kernels and caches: "
        f"{warm_up(model, options=planner_options) * 1e3:.0f} ms)")

    rules = MatchRules(techniques=list(options.techniques)).validate()
    if options.closed_loop:
        say("4/4 fighting closed loop: camera -> detector -> calibration -> rules -> planner "
            "-> servos")
        match = play_closed_loop(scenario, cal, model, rules, seed=options.seed,
                                 planner_options=planner_options,
                                 meshcat=meshcat)
    else:
        say("4/4 striking under the rules")
        rows, trajectory = plan_match(model, seen.targets_A, options.techniques, rules,
                                      rng=np.random.default_rng(options.seed),
                                      options=planner_options)
        match = play_match(scenario, rows, trajectory, meshcat=meshcat)
    if tmp is not None:
        tmp.cleanup()

    strikes = [r for r in match.rows]
    valid = [r for r in strikes if r.outcome is not None and r.outcome.valid]
    plan_ms = [r.plan_ms for r in strikes]
    return {
        "valid_hits": len(valid),
        "strikes": len(strikes),
        "targets_seen": sorted(seen.targets_A),
        "targets_missed": seen.missed,
        "results": {r.technique: (r.outcome.result if r.outcome else "unreachable")
                    for r in strikes},
        "strike_details": [{
            "technique": r.technique,
            "result": r.outcome.result if r.outcome else "unreachable",
            "start_s": round(r.start_s, 3),
            "time_to_contact_s": round(r.outcome.first_hit_time_s - r.start_s, 3)
            if r.outcome and math.isfinite(r.outcome.first_hit_time_s) else None,
            "planned_time_to_contact_s": round(r.planned_contact_s - r.start_s, 3)
            if math.isfinite(r.planned_contact_s) else None,
            "plan_ms": round(r.plan_ms, 1),
            "tip_speed_m_s": _rounded(r.outcome.tip_speed_m_s, 3) if r.outcome else None,
            "peak_force_n": round(r.outcome.peak_force_n, 1) if r.outcome else None,
            "detail": r.outcome.message if r.outcome else r.unreachable,
        } for r in strikes],
        "calibration_samples": cal.samples,
        "calibration_initial_mean_mm": round(cal.initial_mean_mm, 1),
        "calibration_mean_mm": round(cal.mean_mm, 2),
        "calibration_holdout_rms_mm": round(cal.holdout_rms_mm, 2),
        "calibrated_lengths_mm": [round(v * 1e3, 2) for v in cal.robot.lengths3_m],
        "true_lengths_mm": [round(v * 1e3, 2) for v in
                            resolve_robot(scenario.true_robot).lengths3_m],
        "target_error_mm": {k: round(v, 1) for k, v in seen.error_mm.items()},
        "detect_ms": round(seen.detect_ms, 2),
        "opponent_fit": {"distance_m": round(placement.distance_m, 4),
                         "lateral_m": round(placement.lateral_m, 4),
                         "height_m": round(placement.height_m, 4),
                         "yaw_deg": round(placement.yaw_deg, 2)},
        "plan_median_ms": round(statistics.median(plan_ms), 1) if plan_ms else None,
        "match_s": round(match.duration_s, 2),
        "match_sim_real_time_factor": round(match.duration_s / match.sim_wall_s, 1),
        "calibration_wall_s": round(cal.wall_s, 1),
        "total_wall_s": round(time.perf_counter() - t_all, 1),
    }
