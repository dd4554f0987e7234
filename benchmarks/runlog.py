"""Benchmark: the run log of a simulated closed-loop bout -- its size, its cost, its replay.

One bout (each technique struck once, the true calibration, diagrams/sim_camera.yaml)
is fought twice in the same run, with and without a run log (the peer), then the
log is replayed:

* ``log_mb_per_minute``: the log's size per minute of bout (simulated time;
  frames at the bout's 5 Hz camera rate), with the share the camera frames take;
* ``bout_wall_s_logged`` / ``bout_wall_s_unlogged`` and their ratio (medians
  over ``--repeats``): what logging costs the loop;
* ``replay_reproduced_rate``: the fraction of detections (within 0.1 mm) and
  decisions the replay reproduced (1 is the target), and the replay's wall time.

Prints one JSON line last.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from shunjun_drake.app.bout import BoutOptions, make_bout, play_bout
from shunjun_drake.app.match import CalibrationStep, camera_pose_from, fit_opponent, look
from shunjun_drake.app.replay import replay
from shunjun_drake.calibration import PARAMETER_NAMES, Calibration, apply_calibration
from shunjun_drake.calibration.synthetic import true_parameters
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.robot import resolve_robot
from shunjun_drake.rules import MatchRules
from shunjun_drake.runlog import open_run_log, read_log
from shunjun_drake.runlog.topics import FRAME_TOPICS
from shunjun_drake.station.scenario import load_scenario


def true_calibration(robot_name: str) -> Calibration:
    """The simulation's truth as a calibration (so the bout's figures are the log's alone)."""
    p = true_parameters()
    return Calibration(robot_name=robot_name, rotation_vector_rad=p.rotation_vector.tolist(),
                       translation_m=p.translation_m.tolist(), scale_y=p.scale_y,
                       scale_z=p.scale_z, upper_arm_m=float(p.lengths3_m[0]),
                       lower_arm_m=float(p.lengths3_m[1]), wrist_to_tip_m=float(p.lengths3_m[2]),
                       joint_offsets_rad=p.offsets5_rad.tolist(),
                       std={name: 0.0 for name in PARAMETER_NAMES})


def setup():
    scenario = load_scenario("diagrams/sim_camera.yaml")
    cal = true_calibration(scenario.robot)
    robot = apply_calibration(resolve_robot(scenario.robot), cal)
    seen = look(scenario, CalibrationStep(cal, robot, 0, 0, 0, 0, 0, 0, None))
    model = PlanningModel(robot, opponent=fit_opponent(seen.targets_A),
                          camera_pose=camera_pose_from(cal))
    return scenario, cal, robot, model


def fight(scenario, cal, robot, model, techniques, seed):
    options = BoutOptions(seed=seed, duration_s=6.0 * len(techniques) + 3.0)
    bout = make_bout(scenario, cal, robot, model, rules=MatchRules(techniques=techniques),
                     options=options)
    t0 = time.perf_counter()
    result = play_bout(bout, options)
    return result, time.perf_counter() - t0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--techniques", default="men,kote,do")
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    techniques = args.techniques.split(",")
    parts = setup()
    fight(*parts, techniques[:1], args.seed)                 # warm-up: kernels, caches
    logged, unlogged = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            unlogged.append(fight(*parts, techniques, args.seed)[1])
            path = Path(tmp) / f"bout{k}.mcap"
            with open_run_log(path, command="benchmark"):
                result, wall = fight(*parts, techniques, args.seed)
            logged.append(wall)
        data = read_log(path)
        sizes = {}
        for m in data.messages:
            raw = m.data.ByteSize() if hasattr(m.data, "ByteSize") else len(json.dumps(m.data))
            sizes[m.topic] = sizes.get(m.topic, 0) + raw
        bout = data.segments("bout")[0]
        minutes = (data.end.last_time_s - bout.offset_s) / 60.0
        t0 = time.perf_counter()
        rep = replay(path)
        replay_wall = time.perf_counter() - t0
        mb = data.end.file_bytes / 1e6
    frames_raw = sum(v for k, v in sizes.items() if k in FRAME_TOPICS)
    figures = {
        "bout_sim_s": round(minutes * 60.0, 2),
        "strikes": len(result.strikes),
        "frames": len(bout.topic("/camera/depth")),
        "log_mb": round(mb, 3),
        "log_mb_per_minute": round(mb / minutes, 2),
        "frame_share_of_messages": round(frames_raw / max(sum(sizes.values()), 1), 3),
        "bout_wall_s_logged": round(statistics.median(logged), 3),
        "bout_wall_s_unlogged": round(statistics.median(unlogged), 3),
        "logged_over_unlogged": round(statistics.median(logged) / statistics.median(unlogged), 3),
        "replay_reproduced_rate": rep.rate,
        "replay_detections": rep.detections,
        "replay_decisions": rep.decisions,
        "replay_max_error_mm": round(rep.max_error_m * 1e3, 6),
        "replay_wall_s": round(replay_wall, 3),
    }
    for k, v in figures.items():
        print(f"  {k:26s} {v}")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
