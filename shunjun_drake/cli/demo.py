"""`shunjun demo`: the simulated match, headless; prints a table and one JSON line."""

import argparse
import json

from shunjun_drake.app.demo import run_demo
from shunjun_drake.app.match import CALIBRATION_FILES
from shunjun_drake.calibration.solver import MIN_SAMPLES
from shunjun_drake.cli.log import add_log_options, run_log
from shunjun_drake.cli.options import (
    POSES,
    SCENARIO,
    SEED,
    CommaList,
    OutputFile,
    OutputFolder,
    add_contact_speed,
    add_force,
)
from shunjun_drake.rules import TECHNIQUES
from shunjun_drake.station.scenario import load_scenario


def _print_table(figures: dict) -> None:
    print()
    print(f"  calibration: {figures['calibration_samples']} samples, mean residual "
          f"{figures['calibration_initial_mean_mm']:.0f} mm -> {figures['calibration_mean_mm']:.2f} mm "
          f"(hold-out RMS {figures['calibration_holdout_rms_mm']:.2f} mm)")
    print("  targets:     " + ", ".join(f"{k} {v:.1f} mm off" for k, v in
                                        figures["target_error_mm"].items())
          + (f"; not seen: {figures['targets_missed']}" if figures["targets_missed"] else ""))
    header = ("technique", "result", "contact [s]", "planned [s]", "plan [ms]", "tip [m/s]",
              "force [N]")
    rows = [(d["technique"], d["result"],
             "-" if d["time_to_contact_s"] is None else f"{d['time_to_contact_s']:.3f}",
             "-" if d["planned_time_to_contact_s"] is None else
             f"{d['planned_time_to_contact_s']:.3f}", f"{d['plan_ms']:.1f}",
             "-" if d["tip_speed_m_s"] is None else f"{d['tip_speed_m_s']:.2f}",
             "-" if d["peak_force_n"] is None else f"{d['peak_force_n']:.0f}")
            for d in figures["strike_details"]]
    widths = [max(len(str(r[i])) for r in rows + [header]) for i in range(len(header))]
    line = lambda r: "  " + "  ".join(str(v).ljust(w) for v, w in zip(r, widths))
    print(line(header))
    for r in rows:
        print(line(r))
    print(f"  {figures['valid_hits']} of {figures['strikes']} strikes valid; match "
          f"{figures['match_s']:.1f} s simulated at {figures['match_sim_real_time_factor']}x "
          f"real time; {figures['total_wall_s']:.0f} s in all")


def add_subparser(subparsers, name: str, help: str) -> None:
    p = subparsers.add_parser(name, help=help, description=(
        "Simulate Shunjun against the opponent, headless: calibrate camera and arm with the "
        "marker (the seed's 15 parameters), detect the targets, locate the opponent, and "
        "strike each seen target under the ROBO-ken rules with planned strikes played on "
        "the simulated servos. Prints a table and ends with one JSON line."))
    p.add_argument("--scenario", type=SCENARIO, default="sim_camera",
                   help="scenario: a YAML path or a shipped name (default: sim_camera)")
    p.add_argument("--poses", type=POSES, default=50,
                   help=f"calibration poses (default 50; at least {MIN_SAMPLES}, the solve's "
                        f"minimum, and a pose that does not settle is skipped)")
    p.add_argument("--techniques", type=CommaList(TECHNIQUES, what="technique"),
                   default="men,kote,do,tsuki",
                   help="comma-separated techniques to strike (default men,kote,do,tsuki)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the strategy's choices")
    p.add_argument("--out", default=None, type=OutputFolder(CALIBRATION_FILES),
                   help="folder to keep the calibration samples and YAML (default: temporary)")
    p.add_argument("--html", default=None, type=OutputFile(),
                   help="save the Meshcat recording as a standalone page")
    p.add_argument("--closed-loop", action="store_true",
                   help="fight with the whole robot in one diagram: each strike chosen from what "
                        "the camera sees then and planned then (default: plan the match from "
                        "the look, play it open loop)")
    add_contact_speed(p)
    add_force(p, "the page, the run log and the files an earlier demo left in --out")
    add_log_options(p)
    p.set_defaults(func=_cli)


def _cli(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    with run_log(args, "demo"):
        figures = run_demo(scenario, html=args.html, poses=args.poses,
                           techniques=args.techniques, seed=args.seed, workdir=args.out,
                           progress=print, closed_loop=args.closed_loop, overwrite=args.force,
                           contact_speed_m_s=args.contact_speed)
    _print_table(figures)
    print(json.dumps(figures))
    return 0
