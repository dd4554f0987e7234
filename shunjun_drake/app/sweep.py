"""Monte-Carlo bouts: opponents x placements x seeds, on a local process pool or a Ray cluster.

`run_sweep` self-calibrates once (as `shunjun demo` does: app/match.py), then fights
one short closed-loop bout (app/bout.py: each technique once) per job -- an opponent
member, a random placement (within ``spread_m`` and ``spread_deg`` of the rules'
stance) and a strategy seed -- and appends each bout's result to a JSONL file the
moment it is back (one line per bout, flushed and fsync'd), after a header line
naming the sweep. An interrupted sweep keeps what it wrote; ``resume`` reads it,
skips the bouts done and fights the rest (the header must match, and the
calibration saved beside the results is reused, so resumed bouts are the same
sweep's).

Where the bouts run: ``workers = 0`` in this process; ``workers >= 1`` on a
``ProcessPoolExecutor`` of that many spawned processes (`local_results`); or as Ray
tasks on a cluster (app/sweep_ray.py, the optional ``ray`` extra).

The opponent axis enters the scenario in one function, `opponent_scenario`: a
member of the family of simulated opponents (scene/family.py; member 0 is the
shipped opponent, any member up to MAX_MEMBER is a seeded variation).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import math
import multiprocessing
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shunjun_drake.app.bout import BoutOptions, make_bout, play_bout
from shunjun_drake.app.bout_survey import measured_model, measured_planner_options, survey_look
from shunjun_drake.app.match import (
    CalibrationStep,
    calibrate_in_sim,
    camera_pose_from,
    fit_opponent,
    look,
    sensing_margins,
)
from shunjun_drake.app.moving import contact_errors
from shunjun_drake.atomic import write_text
from shunjun_drake.calibration.io import Calibration, apply_calibration, load_calibration
from shunjun_drake.camera.config import NoCamera, SimCamera
from shunjun_drake.config import check, spec
from shunjun_drake.errors import ConfigError
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.stance import clear_stance, with_home
from shunjun_drake.planning.waypoints import load_waypoints
from shunjun_drake.rules import TECHNIQUES, MatchRules
from shunjun_drake.scene.motion import PROFILES, OpponentMotion
from shunjun_drake.scene.opponent import OpponentPlacement
from shunjun_drake.station.scenario import Scenario, controller_robot

#: Version of the results file's layout.
SWEEP_SCHEMA = 1
#: What the plans keep clear of (SweepOptions.obstacles).
OBSTACLES = ("model", "add", "replace")
#: What the plans take the opponent to be (SweepOptions.opponent_model).
OPPONENT_MODELS = ("measured", "shipped")


#: A tracking bout's selector looks every 20 ms, 10 ms off the camera's ticks (as `shunjun
#: run`'s: it decides on the newest frame).
TRACKING_TIMING = {"selector_period_s": 0.02, "selector_offset_s": 0.01}

#: The highest family member a sweep names (members are seeds; 0 is the shipped one).
MAX_MEMBER = 10**6


def available_opponents() -> range:
    """The opponent members a sweep can fight (scene/family.py; 0: the shipped opponent)."""
    return range(MAX_MEMBER + 1)


def opponent_scenario(scenario: Scenario, opponent: int,
                      placement: OpponentPlacement) -> Scenario:
    """The scenario with opponent member `opponent` standing at `placement` (the one place
    the opponent axis enters a scenario)."""
    if opponent not in available_opponents():
        raise ConfigError(f"opponent {opponent} is not a member of the family; members are "
                          f"0..{MAX_MEMBER}")
    return dataclasses.replace(scenario, opponent=dataclasses.replace(placement, member=opponent))


@dataclass
class SweepOptions:
    """What a sweep fights (SI units)."""
    # Opponent members (available_opponents()).
    opponents: list[int] = field(default_factory=lambda: [0], metadata=spec(0, 10**6))
    # Random placements of each opponent, and the seed they are drawn from.
    placements: int = field(default=3, metadata=spec(1, 10**5))
    placement_seed: int = field(default=0, metadata=spec(0, 2**32 - 1))
    # Draw each member's placements of its own (seeded by the placement seed and the
    # member: a member's are the same whichever others the sweep fights); False: one
    # set of placements that every member stands at.
    placement_per_member: bool = False
    # Largest offset of a placement from the rules' stance: distance and sideways [m], turn [deg].
    spread_m: float = field(default=0.05, metadata=spec(0, 0.3, "m"))
    spread_deg: float = field(default=15.0, metadata=spec(0, 60, "deg"))
    # Strategy seeds: one bout per opponent x placement x seed.
    seeds: list[int] = field(default_factory=lambda: [0], metadata=spec(0, 2**32 - 1))
    # Techniques of each bout, each struck `each_technique` times.
    techniques: list[str] = field(default_factory=lambda: ["men", "kote", "do", "tsuki"],
                                  metadata=spec(choices=TECHNIQUES))
    each_technique: int = field(default=1, metadata=spec(1, 10))
    # Sensing and calibration error the strikes allow for [m] (demo's --margin).
    margin_m: float = field(default=0.0, metadata=spec(0, 0.05, "m"))
    # The obstacles each plan keeps clear of: "model" (the fitted opponent model alone),
    # "add" (besides it, the camera's boxes it does not explain) or "replace" (the
    # camera's boxes instead of its opponent parts); planning/seen.py.
    obstacles: str = field(default="add", metadata=spec(choices=OBSTACLES))
    # Speeds of the opponent's motion [m/s] (one bout per speed too; 0: it stands still),
    # its profile (scene/motion.py), and whether the bouts track and lead the targets
    # (app/moving.py; the camera at tracking_camera_hz then).
    opponent_speeds: list[float] = field(default_factory=lambda: [0.0],
                                         metadata=spec(0.0, 0.5, "m/s"))
    motion_profile: str = field(default="sway", metadata=spec(choices=PROFILES))
    tracking: bool = False
    tracking_camera_hz: float = field(default=20.0, metadata=spec(1.0, 120.0, "Hz"))
    # The opponent the plans are made in: "measured" (surveyed at the bout's start:
    # its targets' measured sizes and the seen boxes; app/bout_survey.py) or
    # "shipped" (our opponent model placed by fitting its targets to the seen ones).
    opponent_model: str = field(default="measured", metadata=spec(choices=OPPONENT_MODELS))

    def cross_checks(self):
        for i, k in enumerate(self.opponents):
            if k not in available_opponents():
                yield f"opponents[{i}]", (f"opponent {k} is not a member of the family; "
                                          f"members are 0..{MAX_MEMBER}")
        if not self.opponents or len(set(self.opponents)) != len(self.opponents):
            yield "opponents", "needs at least one opponent, none twice"
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            yield "seeds", "needs at least one seed, none twice"
        if not self.opponent_speeds or len(set(self.opponent_speeds)) != len(self.opponent_speeds):
            yield "opponent_speeds", "needs at least one speed, none twice"
        if not self.techniques or len(set(self.techniques)) != len(self.techniques):
            yield "techniques", "needs at least one technique, none twice"

    def validate(self) -> SweepOptions:
        return check(self, "sweep options", fix="Fix that option.")

    def header(self) -> dict:
        """What identifies the sweep (the results file's first line)."""
        return {"sweep": SWEEP_SCHEMA, **dataclasses.asdict(self)}


@dataclass(frozen=True)
class BoutJob:
    """One bout of a sweep: everything a worker needs, picklable."""
    key: str
    opponent: int
    placement: int
    seed: int
    stance: dict                       # OpponentPlacement fields
    scenario: Scenario
    calibration: Calibration
    techniques: tuple
    each_technique: int
    margin_m: float
    obstacles: str
    motion: OpponentMotion = field(default_factory=OpponentMotion)
    tracking: bool = False
    camera_hz: float = 5.0
    opponent_model: str = "measured"


def draw_placements(options: SweepOptions, member: int | None = None) -> list[OpponentPlacement]:
    """The sweep's random placements, uniform within the spreads of the rules' stance:
    drawn from the placement seed, or with `member` (options.placement_per_member) from
    the seed and that member (numpy's SeedSequence of [seed, member]: member 0's are the
    shared ones, since [seed, 0] seeds as seed does)."""
    rng = np.random.default_rng(options.placement_seed if member is None
                                else [options.placement_seed, member])
    base = OpponentPlacement()
    out = []
    for _ in range(options.placements):
        d, s = rng.uniform(-options.spread_m, options.spread_m, 2)
        yaw = rng.uniform(-options.spread_deg, options.spread_deg)
        out.append(OpponentPlacement(base.distance_m + float(d), base.lateral_m + float(s),
                                     base.height_m, base.yaw_deg + float(yaw)))
    return out


def make_jobs(options: SweepOptions, scenario: Scenario, calibration: Calibration) -> list[BoutJob]:
    """Every bout of the sweep, in a fixed order (opponent, placement, seed)."""
    shared = None if options.placement_per_member else draw_placements(options)
    stances = {o: shared or draw_placements(options, o) for o in options.opponents}
    speeds = options.opponent_speeds
    camera_hz = options.tracking_camera_hz if options.tracking else BoutOptions().camera_rate_hz
    return [BoutJob(f"o{o}-p{p}-s{s}" + (f"-v{v:g}" if speeds != [0.0] else ""), o, p, s,
                    dataclasses.asdict(stance), scenario, calibration, tuple(options.techniques),
                    options.each_technique, options.margin_m, options.obstacles,
                    motion_of(options.motion_profile, v, o, p, s), options.tracking, camera_hz,
                    options.opponent_model)
            for o in options.opponents for p, stance in enumerate(stances[o])
            for s in options.seeds for v in speeds]


def motion_of(profile: str, speed_m_s: float, opponent: int, placement: int,
              seed: int) -> OpponentMotion:
    """A bout's opponent motion: the profile at the speed, seeded by the bout (still at 0)."""
    if speed_m_s <= 0:
        return OpponentMotion()
    return OpponentMotion(profile=profile, speed_m_s=speed_m_s,
                          seed=(opponent * 1_000_003 + placement * 1009 + seed) % 2**32)


def run_bout(job: BoutJob) -> dict:
    """Look, locate, fight one closed-loop bout; the result line (JSON-ready).

    A bout that fails records its error instead of strikes (the sweep goes on).
    """
    t0 = time.perf_counter()
    line = {"key": job.key, "opponent": job.opponent, "placement": job.placement,
            "seed": job.seed, "stance": job.stance, "speed_m_s": job.motion.speed_m_s}
    try:
        scenario = dataclasses.replace(
            opponent_scenario(job.scenario, job.opponent, OpponentPlacement(**job.stance)),
            opponent_motion=job.motion)
        robot = apply_calibration(controller_robot(scenario), job.calibration)
        step = CalibrationStep(job.calibration, robot, 0, math.nan, math.nan, math.nan,
                               math.nan, 0.0, None)
        if job.opponent_model == "measured":     # app/bout_survey.py
            survey = survey_look(scenario, step)
            seen = survey.look
            model = measured_model(robot, survey, camera_pose_from(job.calibration))
        else:
            seen = look(scenario, step)
            model = PlanningModel(robot, opponent=fit_opponent(seen.targets_A),
                                  camera_pose=camera_pose_from(job.calibration))
        waypoints = load_waypoints(robot=robot)
        home_name, home, home_clearance = clear_stance(model, waypoints)
        if home_name != waypoints.home:     # our guard clear of their targets
            waypoints = with_home(waypoints, home)
            scenario = dataclasses.replace(scenario, initial_position_rad=home.tolist())
        options = BoutOptions(seed=job.seed, duration_s=6.0 * len(job.techniques) + 3.0,
                              each_technique=job.each_technique,
                              seen_obstacles=job.obstacles != "model", tracking=job.tracking,
                              **(TRACKING_TIMING if job.tracking else {}),
                              camera_rate_hz=job.camera_hz)
        planner_options = sensing_margins(job.margin_m)
        if job.opponent_model == "measured":
            planner_options = measured_planner_options(planner_options)
        if job.obstacles != "model":
            planner_options = dataclasses.replace(planner_options, seen_obstacles=job.obstacles)
        bout = make_bout(scenario, job.calibration, robot, model,
                         rules=MatchRules(techniques=list(job.techniques)), options=options,
                         planner_options=planner_options, waypoints=waypoints)
        result = play_bout(bout, options)
    except Exception as e:  # one bad bout is a result, not the end of the sweep
        line.update(error=f"{type(e).__name__}: {e}", strikes=[], wall_s=time.perf_counter() - t0)
        return line
    line.update(
        error=None, targets_seen=sorted(seen.targets_A), targets_missed=seen.missed,
        home=home_name, home_clearance_mm=round(home_clearance * 1e3, 1),
        strikes=[{"technique": s.technique, "planned": s.planned and not s.aborted,
                  "result": s.outcome.result if s.outcome else
                  ("aborted" if s.aborted else "unplanned"),
                  "start_s": round(s.start_s, 3),
                  "detail": (s.outcome.message if s.outcome else s.message)[:300]}
                 for s in result.strikes],
        never_hit=[k for k in job.techniques
                   if not any(s.technique == k and s.outcome is not None and s.outcome.valid
                              for s in result.strikes)],
        sim_s=round(result.sim_s, 3), wall_s=round(time.perf_counter() - t0, 3),
        speed_m_s=job.motion.speed_m_s, profile=job.motion.profile, camera_hz=job.camera_hz,
        aborted=sum(s.aborted for s in result.strikes),
        leads=contact_errors(result.strikes, scenario, result.opponent_states))
    return line


# --------------------------------------------------------------------------
# The results file
def read_results(path: Path) -> tuple[dict | None, dict[str, dict]]:
    """(header, {key: line}) of a results file; a torn last line (a killed sweep) is
    ignored."""
    header, lines = None, {}
    with open(path, encoding="utf-8") as f:
        for text in f:
            try:
                doc = json.loads(text)
            except json.JSONDecodeError:
                continue
            if "sweep" in doc and header is None:
                header = doc
            elif "key" in doc:
                lines[doc["key"]] = doc
    return header, lines


class ResultsWriter:
    """Appends result lines to the file, each flushed and fsync'd as it comes."""

    def __init__(self, path: Path, header: dict, *, resume: bool):
        self.path = path
        if resume:
            with open(path, "rb+") as f:       # drop a torn last line before appending
                data = f.read()
                end = data.rfind(b"\n") + 1
                f.truncate(end)
            self._f = open(path, "a", encoding="utf-8")
        else:
            self._f = open(path, "w", encoding="utf-8")
            self.write(header)

    def write(self, doc: dict) -> None:
        self._f.write(json.dumps(doc) + "\n")
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


# --------------------------------------------------------------------------
# Running
def local_results(jobs: list[BoutJob], workers: int) -> Iterator[dict]:
    """Results as they complete: in this process (workers 0) or on a pool of `workers`
    spawned processes (a runner of run_sweep; sweep_ray.ray_runner is the other)."""
    if workers == 0:
        for job in jobs:
            yield run_bout(job)
        return
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = [pool.submit(run_bout, job) for job in jobs]
        try:
            for future in concurrent.futures.as_completed(futures):
                yield future.result()
        finally:
            for future in futures:
                future.cancel()


@dataclass
class SweepRun:
    """What a sweep did: every bout's line (the file's, resumed ones included)."""
    lines: list
    ran: int
    skipped: int
    wall_s: float
    workers: int
    calibration: dict


def run_sweep(scenario: Scenario, options: SweepOptions, out: Path, *, workers: int = 1,
              runner: Callable | None = None, resume: bool = False, calibration_file=None,
              poses: int = 30, progress: Callable | None = None,
              say: Callable[[str], None] | None = None) -> SweepRun:
    """Fight the sweep's bouts, writing each result to `out` (JSONL) as it comes.

    Args:
        workers: processes (0: this one), for the default runner (local_results).
        runner: ``runner(jobs, workers)`` yields each job's result line as it completes
            (default local_results; sweep_ray.ray_runner(address) runs them on Ray).
        calibration_file: a calibration YAML to use; else self-calibrate with `poses`
            poses (saved beside `out` as ``<out>.calibration.yaml`` and reused on resume).
        progress: called with (bouts done, bouts in all) as the bouts start and after
            each one.

    Raises:
        ConfigError: bad options, or `resume` of a file with another sweep's header.
    """
    options.validate()
    say = say or (lambda msg: None)
    if isinstance(scenario.camera, NoCamera):
        scenario = dataclasses.replace(scenario, camera=SimCamera())
    header = options.header()
    done: dict[str, dict] = {}
    if resume and out.exists():
        old, done = read_results(out)
        if old is not None and old != header:
            diff = sorted(k for k in set(old) | set(header) if old.get(k) != header.get(k))
            raise ConfigError(f"{out} holds another sweep (its {', '.join(diff)} differ); "
                              f"resume it with the same options, or --force to start over")
    resume = resume and out.exists()
    cal_path = out.with_suffix(".calibration.yaml")
    calibration, cal_info = _calibration(scenario, calibration_file, cal_path, poses,
                                         reuse=resume, say=say)
    apply_calibration(controller_robot(scenario), calibration)   # for this robot, or raise now
    jobs = make_jobs(options, scenario, calibration)
    todo = [j for j in jobs if j.key not in done or done[j.key].get("error")]
    skipped = len(jobs) - len(todo)
    if skipped:
        say(f"resuming: {skipped} of {len(jobs)} bouts done, {len(todo)} to fight")
    t0 = time.perf_counter()
    writer = ResultsWriter(out, header, resume=resume)
    results = dict(done)
    if progress:
        progress(skipped, len(jobs))
    try:
        for n, line in enumerate((runner or local_results)(todo, workers), 1):
            writer.write(line)
            results[line["key"]] = line
            if progress:
                progress(skipped + n, len(jobs))
    finally:
        writer.close()
    lines = [results[j.key] for j in jobs if j.key in results]
    return SweepRun(lines, len(todo), skipped, time.perf_counter() - t0, workers, cal_info)


def _calibration(scenario, calibration_file, cal_path: Path, poses: int, *, reuse: bool,
                 say) -> tuple[Calibration, dict]:
    """The sweep's calibration: the given file, the one a resumed sweep saved, or a new
    self-calibration (saved at cal_path)."""
    if calibration_file is not None:
        return load_calibration(calibration_file), {"file": str(calibration_file)}
    if reuse and cal_path.exists():
        say(f"using the sweep's calibration {cal_path}")
        return load_calibration(cal_path), {"file": str(cal_path)}
    say(f"self-calibrating: {poses} poses with the marker on the shinai tip")
    with tempfile.TemporaryDirectory(prefix="shunjun_sweep_") as tmp:
        step = calibrate_in_sim(scenario, Path(tmp), poses=poses)
        text = Path(step.path).read_text(encoding="utf-8")
    write_text(cal_path, text)
    say(f"    mean residual {step.initial_mean_mm:.0f} mm -> {step.mean_mm:.2f} mm "
        f"({step.samples} samples), saved {cal_path}")
    return step.calibration, {"file": str(cal_path), "samples": step.samples,
                              "mean_mm": round(step.mean_mm, 2)}
