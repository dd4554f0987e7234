"""Moving-opponent benchmark: valid hits on an opponent that moves, tracked and led.

Runs ``shunjun sweep --track --opponent-speed 0,0.1,0.2`` over ``--members``
members of the opponent family (0 and the seeded ones) x ``--placements``
random placements (+-5 cm, +-15 deg), the opponent moving along ``--motion``
(scene/motion.py; one bout per speed, seeded by the bout), with the
simulation's true calibration (the sweep's self-calibration is left out: the
motion is what is measured). Every bout: camera at 20 Hz -> detector ->
CameraToArm -> TargetTracker -> frame gate -> selector -> TrackingStrikePlanner
(aim at the plan's own contact time, commit point, abort) -> servos; each strike
judged from the simulated contacts with the moving opponent.

Figures (one JSON line last):

* ``valid_hit_rate_static`` / ``_10cm_s`` / ``_20cm_s``: valid hits over the
  strikes made at each speed (aborted strikes are not strikes made; their count
  is ``aborted_*``), and ``fouls`` over all;
* ``tracker_error_mm_median`` / ``_p95`` of the moving bouts: the aim's distance
  from the true target centre (the opponent's logged joints) at the planned contact
  (``unled_error_mm_*``: where the target truly was at the frame, against the same);
  ``unplanned_*``: strikes the planner found no clear swing for;
* ``frame_to_contact_ms_median`` (the strike's end-to-end latency from the frame it
  was planned from to its contact) and ``frame_to_plan_ms_median`` (the frame to
  the plan's start, in the bout's time), ``plan_iterations_median``;
* ``opponent_shift_mm_*``: how far the plans moved the model's opponent to where the
  tracks predicted it at the contact (planning/moving.py; static: the survey's fit
  against the tracks, ~0);
* ``camera_hz_bout``: the camera's rate in the bouts; ``camera_hz_allowed``: the
  rate rendering and detection allow on this machine (1 / the median wall time of
  rendering one SimCamera frame and detecting its targets).

Where a bout's time goes (cProfile of one 20 cm/s bout, 27 s simulated): the camera
(rendering, the ToF model, detection) 46 %, planning 31 % (IK solves: most of it for
strikes that were then aborted or found unreachable), the tracker 5 %, the hit monitor
3 %; a fresh checkout's first bout also compiles the numba kernels (half of it, once).
So the figures come from strikes that land: more of them per bout (``--each-technique``,
default 2), fewer aborted ones (the tracker's sway model), bouts on the sweep's process
pool (``--workers``).

    .venv/bin/python benchmarks/moving.py [--members 4] [--placements 1] [--workers 2]
    .venv/bin/python benchmarks/moving.py --from-results DIR/moving_sweep.jsonl
"""

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pydrake.systems.analysis import Simulator  # noqa: E402

from shunjun_drake.app.match import LOOK_RAD  # noqa: E402
from shunjun_drake.app.sweep import read_results  # noqa: E402
from shunjun_drake.calibration import save_calibration  # noqa: E402
from shunjun_drake.cli import main as shunjun  # noqa: E402
from shunjun_drake.perception import DetectorConfig, detect_targets  # noqa: E402
from shunjun_drake.station.builder import make_station  # noqa: E402
from shunjun_drake.station.scenario import load_scenario  # noqa: E402
from tests.test_bout import true_calibration  # noqa: E402

SPEEDS = (0.0, 0.1, 0.2)


def camera_hz_allowed(frames: int = 10, rate_hz: float = 20.0) -> float:
    """1 / median wall time of one rendered SimCamera frame plus its detection."""
    scenario = load_scenario("sim_camera")
    scenario = dataclasses.replace(scenario, camera=dataclasses.replace(scenario.camera,
                                                                        rate_hz=rate_hz),
                                   initial_position_rad=list(LOOK_RAD))
    station = make_station(scenario)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    station.GetInputPort("position").FixValue(context, np.array(LOOK_RAD))
    simulator.Initialize()
    config, walls = DetectorConfig(), []
    for i in range(1, frames + 2):
        t0 = time.perf_counter()
        simulator.AdvanceTo(i / rate_hz)
        cloud = station.GetOutputPort("point_cloud_C").Eval(context)
        detect_targets(cloud, config)
        walls.append(time.perf_counter() - t0)
    return 1.0 / statistics.median(walls[1:])     # the first frame sets the renderer up


def _rate(strikes) -> float | None:
    made = [s for s in strikes if s["planned"]]
    return round(sum(s["result"] == "valid_hit" for s in made) / len(made), 3) if made else None


def figures_of(lines: list[dict]) -> dict:
    by_speed = {v: [s for line in lines if not line.get("error")
                    and abs(line["speed_m_s"] - v) < 1e-9 for s in line["strikes"]]
                for v in SPEEDS}
    leads = [e for line in lines if not line.get("error") and line["speed_m_s"] > 0
             for e in line.get("leads", [])]
    errors = [e["error_m"] * 1e3 for e in leads]
    unled = [e["unled_error_m"] * 1e3 for e in leads if "unled_error_m" in e]
    f2c = [e["frame_to_contact_s"] * 1e3 for line in lines if not line.get("error")
           for e in line.get("leads", [])]
    f2p = [e["frame_to_plan_s"] * 1e3 for line in lines if not line.get("error")
           for e in line.get("leads", [])]
    its = [e["iterations"] for line in lines if not line.get("error")
           for e in line.get("leads", [])]
    shifts = {moving: [e["opponent_shift_m"] * 1e3 for line in lines if not line.get("error")
                       and (line["speed_m_s"] > 0) == moving for e in line.get("leads", [])
                       if "opponent_shift_m" in e] for moving in (False, True)}
    name = {0.0: "static", 0.1: "10cm_s", 0.2: "20cm_s"}
    out = {}
    for v in SPEEDS:
        out[f"valid_hit_rate_{name[v]}"] = _rate(by_speed[v])
        out[f"strikes_made_{name[v]}"] = sum(s["planned"] for s in by_speed[v])
        out[f"aborted_{name[v]}"] = sum(s["result"] == "aborted" for s in by_speed[v])
        out[f"unplanned_{name[v]}"] = sum(s["result"] == "unplanned" for s in by_speed[v])
    out["fouls"] = sum(s["result"] == "foul" for v in SPEEDS for s in by_speed[v])
    out["by_technique_moving"] = {
        k: _rate([s for v in SPEEDS[1:] for s in by_speed[v] if s["technique"] == k])
        for k in sorted({s["technique"] for v in SPEEDS for s in by_speed[v]})}
    pct = (lambda xs, q: round(float(np.percentile(xs, q)), 1) if xs else None)
    out.update(tracker_error_mm_median=pct(errors, 50), tracker_error_mm_p95=pct(errors, 95),
               tracker_error_strikes=len(errors),
               unled_error_mm_median=pct(unled, 50), unled_error_mm_p95=pct(unled, 95),
               frame_to_contact_ms_median=pct(f2c, 50), frame_to_plan_ms_median=pct(f2p, 50),
               plan_iterations_median=pct(its, 50),
               opponent_shift_mm_p95_static=pct(shifts[False], 95),
               opponent_shift_mm_median_moving=pct(shifts[True], 50),
               opponent_shift_mm_p95_moving=pct(shifts[True], 95),
               bout_errors=sum(1 for line in lines if line.get("error")))
    return out


def main(members: int = 4, placements: int = 1, workers: int = 2, motion: str = "sway",
         techniques: str = "men,kote,do,tsuki", out_dir: Path | None = None,
         each_technique: int = 2) -> dict:
    with tempfile.TemporaryDirectory(prefix="shunjun_bench_moving_") as tmp:
        folder = Path(out_dir or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        calibration = str(save_calibration(true_calibration("nominal"),
                                           Path(tmp) / "true.calibration.yaml"))
        out = folder / "moving_sweep.jsonl"
        t0 = time.perf_counter()
        code = shunjun(["sweep", "--opponents", f"0-{members - 1}",
                        "--placements", str(placements), "--track",
                        "--opponent-speed", ",".join(f"{v:g}" for v in SPEEDS),
                        "--motion", motion, "--techniques", techniques,
                        "--each-technique", str(each_technique),
                        "--workers", str(workers), "--calibration", calibration,
                        "--out", str(out), "--force"])
        wall = time.perf_counter() - t0
        _, lines = read_results(out)
        lines = list(lines.values())
    figures = {"members": members, "placements": placements, "motion": motion,
               "each_technique": each_technique,
               "techniques": techniques.split(","), "bouts": len(lines), "sweep_exit": code,
               "sweep_wall_s": round(wall, 1), **figures_of(lines),
               "camera_hz_bout": sorted({line.get("camera_hz") for line in lines}),
               "camera_hz_allowed": round(camera_hz_allowed(), 1)}
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--members", type=int, default=4)
    parser.add_argument("--placements", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--motion", default="sway")
    parser.add_argument("--techniques", default="men,kote,do,tsuki")
    parser.add_argument("--each-technique", type=int, default=2,
                        help="strikes of each technique per bout (default 2: a bout's set-up, "
                             "its survey and its first frames, shared by twice the strikes)")
    parser.add_argument("--out-dir", type=Path, default=None,
                        help="keep the sweep's results here (default: a temporary folder)")
    parser.add_argument("--from-results", type=Path, default=None,
                        help="only summarize this sweep's results file (e.g. an interrupted "
                             "run's: the bouts it holds)")
    args = parser.parse_args()
    if args.from_results is not None:
        _, held = read_results(args.from_results)
        held = list(held.values())
        print(json.dumps({"results": str(args.from_results), "bouts": len(held),
                          **figures_of(held),
                          "camera_hz_bout": sorted({line.get("camera_hz") for line in held}),
                          "camera_hz_allowed": round(camera_hz_allowed(), 1)}))
        sys.exit(0)
    main(args.members, args.placements, args.workers, args.motion, args.techniques,
         args.out_dir, args.each_technique)
