"""The closed-loop robot on the real station: `shunjun run`'s bout.

What bout.py wires in simulation, on the station the scenario names (the real
servos, or hardware in the loop over the emulator): camera -> TargetDetector
-> CameraToArm -> FrameGate -> StrikeSelector -> StrikePlanner ->
IcsServoInterface, in real time, for `duration_s`; with ``tracking`` the
TargetTracker and the TrackingStrikePlanner of the simulated bout
(app/moving.py) aim at where each target will be at the plan's contact. The calibration is the
scenario's, or (``calibrate_poses``) one collected there and then: the marker
on the shinai tip is driven through generated poses, measured through the
camera and the detector, and the 15 parameters are solved from the ruler
model, as app/collect.py does on any station with a camera. The planner
keeps clear of the opponent's body where the scenario places it.

:func:`fight` returns the figures `shunjun run` prints as its JSON line:
every strike's verdict (on hardware from the mirror's geometry), the rules
kept, the servo bus's health and safe stop, the camera's stalls, and each
strike's time from its camera frame to its first servo command.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import statistics
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shunjun_drake.app.bout import BoutOptions, make_bout, play_bout
from shunjun_drake.app.match import calibrate_in_sim, camera_pose_from, sensing_margins
from shunjun_drake.app.moving import tracking_figures
from shunjun_drake.app.officiate import add_observers, make_officials, match_figures
from shunjun_drake.calibration.io import load_calibration
from shunjun_drake.camera.config import NoCamera
from shunjun_drake.errors import ConfigError
from shunjun_drake.match.commands import load_referee_script
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import warm_up
from shunjun_drake.rules import Attack, MatchRules, allowed_techniques
from shunjun_drake.station.scenario import Scenario, controller_robot
from shunjun_drake.strategy import SelectorConfig

log = logging.getLogger(__name__)


@dataclass
class FightOptions:
    """How the robot fights on the station (SI units)."""
    # Length of the bout [s] (real time on hardware).
    duration_s: float = 60.0
    # Camera frames during the bout [Hz], and how often the selector looks [s].
    camera_rate_hz: float = 10.0
    selector_period_s: float = 0.02
    # ... first at this offset: off the camera's ticks, so it decides on a frame 10 ms old,
    # and only on a frame at most decide_within_s old (the next frame, if need be).
    selector_offset_s: float = 0.01
    decide_within_s: float = 0.035
    # Back in chudan this long before the next strike [s].
    rest_s: float = 0.3
    # No strike before the servos' soft start ends and this much more [s].
    settle_s: float = 1.0
    # Seed of the selector's random choices.
    seed: int = 0
    # How the selector chooses: "uniform" (at random) or "most_likely" (by each plan's
    # hit probability; strategy.SelectorConfig).
    choice: str = "uniform"
    # Sensing and calibration error the strikes allow for [m].
    margin_m: float = 0.002
    # A frame older than this is stale: no strike starts [s].
    max_frame_age_s: float = 0.5
    # Calibrate first with this many marker poses (0: the scenario's calibration).
    calibrate_poses: int = 0
    # The tip's speed at contact (None: PlannerOptions' default) [m/s].
    contact_speed_m_s: float | None = None
    # Where the calibration's samples and YAML go (None: a temporary folder).
    workdir: Path | None = None
    # Replace the calibration files an earlier run left in workdir.
    overwrite: bool = False
    # The referee's timed script (YAML; app/officiate.py), and the operator's keys
    # (stdin a terminal); without either (or a Meshcat's buttons) no referee: the
    # robot fights from the start. Every strike is called (played: on the speaker).
    referee_script: Path | None = None
    keyboard: bool = False
    play_calls: bool = False
    # Track the targets across frames and aim where each will be at its contact, with a
    # commit point and an abort (app/moving.py, as the simulated bout's), and the
    # tracker's and the aim's options (tracking.TrackerOptions, planning.moving.LeadOptions;
    # None: their defaults); False: strike where the newest frame shows the target.
    tracking: bool = False
    tracker: object = None
    lead: object = None
    # The ICS emulator's byte log (app/hil.EmulatorProcess byte_log): the halt and free
    # figures are read from what reached the servos (None: from the sent commands).
    byte_log: Path | None = None
    # The hit judge gives the referee its points as they are earned, and the match ends at
    # the points that win (BoutOptions.judge_live); False: a measurement bout whose referee
    # script runs to its end whatever the score (the score only judged afterwards).
    judge_live: bool = True


def rule_violations(strikes, rules: MatchRules) -> int:
    """Strikes the timing rules did not allow when they were chosen."""
    history, bad = [], 0
    for s in strikes:
        if s.technique not in allowed_techniques(history, s.start_s, rules):
            bad += 1
        history.append(Attack(s.technique, s.start_s))
    return bad


def out_of_limit_commands(commanded, robot) -> int:
    """Logged commanded angles (times, (5, N)) outside the robot's joint limits."""
    if commanded is None:
        return 0
    q = np.asarray(commanded[1])
    lo, hi = np.asarray(robot.lower)[:, None], np.asarray(robot.upper)[:, None]
    return int(np.any((q < lo - 1e-9) | (q > hi + 1e-9), axis=0).sum())


def _max(values) -> float | None:
    values = [v for v in values if math.isfinite(v)]
    return round(max(values), 1) if values else None


def _median(values) -> float | None:
    values = [v for v in values if math.isfinite(v)]
    return round(statistics.median(values), 1) if values else None


def fight(scenario: Scenario, options: FightOptions | None = None, *, rules=None,
          progress=None, during=None, meshcat=None) -> dict:
    """Calibrate when asked, then fight for options.duration_s, officiated (the calls,
    the referee: app/officiate.py); the figures.

    `during(t, busy)` is play_bout's hook (a fault injected mid-bout, an operator);
    `meshcat`, when open, shows the bout and the referee's buttons.

    Raises:
        ConfigError: the scenario has no camera, or no calibration and none is to be made.
    """
    options = options or FightOptions()
    say = progress or log.info
    if isinstance(scenario.camera, NoCamera):
        raise ConfigError("the robot fights from what its camera sees, and the scenario has "
                          "`camera: !NoCamera {}`; configure its camera, or play one strike "
                          "open loop with --motion")
    # A bad referee script is refused before anything moves.
    script = (load_referee_script(options.referee_script)
              if options.referee_script is not None else None)
    figures: dict = {}
    tmp = None
    if options.calibrate_poses:
        workdir = None if options.workdir is None else Path(options.workdir)
        if workdir is None:
            tmp = tempfile.TemporaryDirectory(prefix="shunjun_run_")
            workdir = Path(tmp.name)
        workdir.mkdir(parents=True, exist_ok=True)
        say(f"calibrating: {options.calibrate_poses} marker poses through the camera")
        cal = calibrate_in_sim(scenario, workdir, poses=options.calibrate_poses,
                               overwrite=options.overwrite)
        say(f"    mean residual {cal.initial_mean_mm:.0f} mm -> {cal.mean_mm:.2f} mm "
            f"({cal.samples} samples, {cal.wall_s:.0f} s)")
        scenario = dataclasses.replace(scenario, calibration=str(cal.path))
        figures.update(calibration_samples=cal.samples,
                       calibration_initial_mean_mm=round(cal.initial_mean_mm, 1),
                       calibration_mean_mm=round(cal.mean_mm, 2),
                       calibration_holdout_rms_mm=round(cal.holdout_rms_mm, 2),
                       calibrated_lengths_mm=[round(v * 1e3, 2) for v in cal.robot.lengths3_m],
                       calibration_wall_s=round(cal.wall_s, 1))
    elif not scenario.calibration:
        raise ConfigError("the robot maps what its camera sees into the arm frame with a "
                          "calibration, and the scenario has `calibration: \"\"`; name a "
                          "calibration YAML there (`shunjun calibrate solve`) or calibrate "
                          "first (`shunjun run --self-calibrate`)")
    calibration = load_calibration(scenario.calibration)
    robot = controller_robot(scenario)
    model = PlanningModel(robot, opponent=scenario.opponent,
                          camera_pose=camera_pose_from(calibration))
    planner_options = sensing_margins(options.margin_m)
    if options.contact_speed_m_s is not None:
        planner_options = dataclasses.replace(planner_options,
                                              contact_speed_m_s=options.contact_speed_m_s)
    warm_up(model, options=planner_options)
    rules = (rules or MatchRules()).validate()
    ramp = getattr(scenario.servos, "soft_start_ramp_s", 0.0)
    bout_options = BoutOptions(duration_s=options.duration_s,
                               camera_rate_hz=options.camera_rate_hz,
                               selector_period_s=options.selector_period_s,
                               selector_offset_s=options.selector_offset_s,
                               rest_s=options.rest_s, start_s=ramp + options.settle_s,
                               seed=options.seed, each_technique=0,
                               max_frame_age_s=options.max_frame_age_s,
                               decide_within_s=options.decide_within_s,
                               selector=SelectorConfig(options.choice).validate(),
                               judge_live=options.judge_live,
                               tracking=options.tracking, tracker=options.tracker,
                               lead=options.lead)
    with make_officials(scenario, robot, script=script,
                        keyboard=options.keyboard, meshcat=meshcat,
                        play=options.play_calls, model=model) as officials:
        bout = make_bout(scenario, calibration, robot, model, rules=rules, options=bout_options,
                         planner_options=planner_options, meshcat=meshcat,
                         announcer=officials.announcer, referee=officials.referee,
                         observe=add_observers(officials))
        say(f"fighting for {options.duration_s:g} s: camera -> detector -> calibration -> "
            f"rules -> announcer -> planner -> {'referee -> ' if officials.referee else ''}"
            f"servos")
        result = play_bout(bout, bout_options, progress=lambda s: say(
            f"    {s.start_s:6.2f} s {s.technique:5s} "
            f"{s.outcome.result if s.outcome else 'not planned: ' + s.message}"),
            during=during)
    if tmp is not None:
        tmp.cleanup()
    servo, camera = result.servo_status, result.camera_status
    if servo is not None and servo.safe_stop:
        say(f"the servos stopped the bout at t={servo.safe_stop_time_s:.2f} s ({servo.mode}): "
            f"{servo.last_error}")
    if camera is not None and camera.stalls:
        say(f"the camera stopped delivering {camera.stalls} time(s), {camera.stale_s:.1f} s "
            f"in all; at the end: {camera.message}")
    figures.update(bout_figures(result, rules, robot))
    if options.tracking:
        figures.update(tracking_figures(result, scenario))
    figures.update(match_figures(result, officials, byte_log=options.byte_log))
    return figures


def _verdict(strike) -> str:
    """A strike's result: its judged verdict, aborted (given up before its commit point:
    planning/moving.py) or not planned."""
    if strike.outcome is not None:
        return strike.outcome.result
    return "aborted" if strike.aborted else "not_planned"


def bout_figures(result, rules: MatchRules, robot) -> dict:
    """The JSON figures of a bout's result."""
    strikes = result.strikes
    verdicts = Counter(_verdict(s) for s in strikes)
    judged = [s for s in strikes if s.outcome is not None]
    servo, camera = result.servo_status, result.camera_status
    f2c = [t.frame_to_command_ms for t in result.timings]
    f2c_sim = [t.frame_to_command_sim_ms for t in result.timings]
    health = servo.health if servo is not None else []
    return {
        "strikes": len(strikes),
        "valid_hits": verdicts["valid_hit"],
        "valid_hit_rate": round(verdicts["valid_hit"] / len(judged), 3) if judged else None,
        "verdicts": dict(verdicts),
        "interrupted_strikes": sum(s.interrupted for s in strikes),
        "rule_violations": rule_violations(strikes, rules),
        "strike_details": [{
            "technique": s.technique, "start_s": round(s.start_s, 3),
            "result": _verdict(s),
            "interrupted": s.interrupted,
            "detail": s.outcome.message if s.outcome else s.message,
            "plan_ms": round(s.plan_ms, 1) if math.isfinite(s.plan_ms) else None,
            "hit_probability": (s.hit_probability if math.isfinite(s.hit_probability)
                                else None),
        } for s in strikes],
        "bout_s": round(result.sim_s, 2),
        "wall_s": round(result.wall_s, 2),
        "real_time_factor": round(result.sim_s / result.wall_s, 3) if result.wall_s else None,
        "lag_dropped_s": round(result.lag_dropped_s, 2),
        "reading_glitches": result.reading_glitches,
        "frame_to_command_median_ms": _median(f2c),
        "frame_to_command_max_ms": _max(f2c),
        "frame_to_command_sim_median_ms": _median(f2c_sim),
        "servo_mode": servo.mode if servo is not None else None,
        "safe_stop": bool(servo is not None and servo.safe_stop),
        "safe_stop_time_s": round(servo.safe_stop_time_s, 3)
        if servo is not None and math.isfinite(servo.safe_stop_time_s) else None,
        "last_error": servo.last_error if servo is not None else "",
        "bus_transactions": sum(h.transactions for h in health),
        "bus_retries": sum(h.retries for h in health),
        "bus_failures": sum(h.failures for h in health),
        "bus_timeouts": sum(h.timeouts for h in health),
        "bus_bad_replies": sum(h.bad_replies for h in health),
        "servo_update_ms": round(servo.update_duration_s * 1e3, 2)
        if servo is not None and math.isfinite(servo.update_duration_s) else None,
        "rejected_commands": servo.rejected_commands if servo is not None else 0,
        "out_of_limit_commands": out_of_limit_commands(result.commanded, robot),
        "camera_fresh": bool(camera.fresh) if camera is not None else None,
        "camera_stalls": camera.stalls if camera is not None else 0,
        "camera_stale_s": round(camera.stale_s, 2) if camera is not None else 0.0,
        "camera_status": camera.message if camera is not None else "",
    }
