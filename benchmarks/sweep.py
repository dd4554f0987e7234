"""Sweep speed: bouts per minute on a local process pool of 1 and of 2 workers (scaling).

The same bouts both times -- `--placements` random placements of the shipped
opponent, one seed, every technique once -- with the simulation's true calibration
(the sweep's one self-calibration is left out: it is paid once, not per bout). The
pools' start-up (spawned processes, imports, compiled kernels loaded) is counted: a
sweep pays it. Each pool runs `--repeats` times; the medians are reported with
their ratio. Prints one JSON line last.

    python benchmarks/sweep.py [--placements 4] [--repeats 1]
"""
import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from shunjun_drake.app.sweep import SweepOptions, run_sweep  # noqa: E402
from shunjun_drake.app.sweep_report import summarize  # noqa: E402
from shunjun_drake.calibration import save_calibration  # noqa: E402
from shunjun_drake.station.scenario import load_scenario  # noqa: E402
from tests.test_bout import true_calibration  # noqa: E402


def bouts_per_minute(workers: int, options: SweepOptions, calibration: str, folder: Path,
                     run: int) -> tuple[float, dict]:
    out = folder / f"w{workers}_r{run}.jsonl"
    t0 = time.perf_counter()
    sweep = run_sweep(load_scenario("sim_camera"), options, out, workers=workers,
                      calibration_file=calibration)
    wall = time.perf_counter() - t0
    figures = summarize(sweep.lines, options.techniques, wall_s=wall, ran=sweep.ran,
                        workers=workers)
    print(f"{workers} worker(s), run {run}: {sweep.ran} bouts in {wall:.1f} s -> "
          f"{60 * sweep.ran / wall:.2f} bouts/min (hit rate {figures['hit_rate']})", flush=True)
    return 60 * sweep.ran / wall, figures


def main(placements: int = 4, repeats: int = 1) -> dict:
    options = SweepOptions(placements=placements)
    with tempfile.TemporaryDirectory(prefix="shunjun_bench_sweep_") as tmp:
        folder = Path(tmp)
        calibration = str(save_calibration(true_calibration("nominal"),
                                           folder / "true.calibration.yaml"))
        rates, last = {}, {}
        for workers in (1, 2):
            runs = [bouts_per_minute(workers, options, calibration, folder, r)
                    for r in range(repeats)]
            rates[workers] = statistics.median(r for r, _ in runs)
            last[workers] = runs[-1][1]
    figures = {
        "bouts": placements,
        "techniques": options.techniques,
        "repeats": repeats,
        "bouts_per_minute_1_worker": round(rates[1], 2),
        "bouts_per_minute_2_workers": round(rates[2], 2),
        "scaling_2_vs_1": round(rates[2] / rates[1], 2),
        "hit_rate_1_worker": last[1]["hit_rate"],
        "hit_rate_2_workers": last[2]["hit_rate"],
        "fouls": last[1]["foul"] + last[2]["foul"],
    }
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--placements", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    main(args.placements, args.repeats)
