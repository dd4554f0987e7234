"""`shunjun sweep`: Monte-Carlo bouts over opponents x placements x seeds; a progress bar,
a results table, a plot and one JSON line last."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tqdm import tqdm

from shunjun_drake.app.sweep import (
    MAX_MEMBER,
    OBSTACLES,
    OPPONENT_MODELS,
    SweepOptions,
    run_sweep,
)
from shunjun_drake.app.sweep_report import plot_hit_rates, summarize, table
from shunjun_drake.cli.options import (
    POSES,
    SCENARIO,
    SEED,
    CommaList,
    InputFile,
    Number,
    OutputFile,
    Text,
    add_force,
)
from shunjun_drake.errors import ConfigError
from shunjun_drake.rules import TECHNIQUES
from shunjun_drake.scene.motion import PROFILES
from shunjun_drake.station.scenario import load_scenario

#: Files written beside the results (``--out``): the plot and the self-calibration.
SIBLINGS = (".png", ".calibration.yaml")


def add_subparser(subparsers, name: str, help: str) -> None:
    p = subparsers.add_parser(name, help=help, description=(
        "Fight many short closed-loop bouts in simulation -- every opponent member at random "
        "placements, with several strategy seeds -- after one self-calibration, and report "
        "the hit rate by technique and placement. Each bout's result is appended to --out "
        "(JSONL) as it comes, so an interrupted sweep keeps them and --resume continues it. "
        "Prints a table, writes a plot beside --out (.png) and ends with one JSON line."))
    p.add_argument("--scenario", type=SCENARIO, default="sim_camera",
                   help="scenario: a YAML path or a shipped name (default: sim_camera)")
    p.add_argument("--opponents", default="0",
                   type=CommaList(item=Number(int, 0, MAX_MEMBER), ranges=True,
                                  what="opponent member"),
                   help="opponent members of the simulated family, e.g. 0-49 (default 0, the "
                        "shipped opponent)")
    p.add_argument("--placements", type=Number(int, 1, 10**5), default=3,
                   help="random placements of each opponent (default 3)")
    p.add_argument("--placement-seed", type=SEED, default=0,
                   help="seed the placements are drawn from (default 0)")
    p.add_argument("--placement-per-member", action="store_true",
                   help="draw each opponent member's placements of its own (from the seed and "
                        "the member); default: every member stands at the same placements")
    p.add_argument("--spread-cm", type=Number(float, 0, 30), default=5.0,
                   help="largest offset of a placement in distance and sideways [cm] (default 5)")
    p.add_argument("--spread-deg", type=Number(float, 0, 60), default=15.0,
                   help="largest turn of a placement [deg] (default 15)")
    p.add_argument("--seeds", type=CommaList(item=SEED, ranges=True, what="seed"), default="0",
                   help="strategy seeds, e.g. 0-4 or 0,7 (default 0); one bout per opponent, "
                        "placement and seed")
    p.add_argument("--techniques", type=CommaList(TECHNIQUES, what="technique"),
                   default="men,kote,do,tsuki",
                   help="techniques of each bout, each struck --each-technique times "
                        "(default men,kote,do,tsuki)")
    p.add_argument("--each-technique", type=Number(int, 1, 10), default=1,
                   help="strikes of each technique per bout (default 1; more: more strikes "
                        "per bout's set-up)")
    p.add_argument("--margin-mm", type=Number(float, 0, 50), default=0.0,
                   help="sensing error the strikes allow for [mm] (default 0)")
    p.add_argument("--obstacles", choices=OBSTACLES, default="add",
                   help="what each plan keeps clear of: the fitted opponent model alone "
                        "(model), besides it the camera's boxes it does not explain (add, the "
                        "default), or the camera's boxes instead of its opponent parts (replace)")
    p.add_argument("--opponent-speed", type=CommaList(item=Number(float, 0, 0.5),
                                                      what="speed [m/s]"), default="0",
                   help="speeds of the opponent's motion [m/s], e.g. 0,0.1,0.2: one bout per "
                        "speed too (default 0: it stands still)")
    p.add_argument("--motion", choices=PROFILES, default="sway",
                   help="the moving opponent's profile (default sway; scene/motion.py)")
    p.add_argument("--track", action="store_true",
                   help="track the targets across frames and aim at the contact (camera at "
                        "20 Hz; app/moving.py)")
    p.add_argument("--opponent-model", choices=OPPONENT_MODELS, default="measured",
                   help="what the plans take the opponent to be: surveyed at each bout's "
                        "start, its targets' measured sizes and the seen parts (measured, the "
                        "default), or our shipped model placed on the seen targets (shipped)")
    p.add_argument("--workers", type=Number(int, 0, 512), default=1,
                   help="processes of the local pool (default 1; 0: in this process)")
    p.add_argument("--ray", type=Text("Ray address"), default=None, metavar="ADDRESS",
                   help="run the bouts as Ray tasks on the cluster at ADDRESS ('local': a Ray "
                        "started here with --workers CPUs); needs the ray extra")
    p.add_argument("--poses", type=POSES, default=30,
                   help="self-calibration poses (default 30)")
    p.add_argument("--calibration", type=InputFile("calibration YAML"), default=None,
                   help="use this calibration instead of self-calibrating")
    p.add_argument("--out", type=OutputFile(siblings=SIBLINGS, resumable=True),
                   default="sweep.jsonl",
                   help="results, one JSON line per bout (default sweep.jsonl); the plot and "
                        "the self-calibration go beside it (.png, .calibration.yaml)")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep in --out, skipping the bouts it holds")
    add_force(p, "--out and the files beside it")
    p.set_defaults(func=_cli)


def _cli(args: argparse.Namespace) -> int:
    if args.resume and args.force:
        raise ConfigError("--resume and --force contradict each other: --resume continues "
                              "--out, --force starts it over; pass one")
    if args.resume and not Path(args.out).exists():
        raise ConfigError(f"--resume: {args.out} does not exist; drop --resume to start it")
    options = SweepOptions(opponents=[int(k) for k in args.opponents],
                           placements=args.placements, placement_seed=args.placement_seed,
                           placement_per_member=args.placement_per_member,
                           spread_m=args.spread_cm / 100, spread_deg=args.spread_deg,
                           seeds=args.seeds, techniques=args.techniques,
                           each_technique=args.each_technique,
                           margin_m=args.margin_mm / 1000, obstacles=args.obstacles,
                           opponent_speeds=[float(v) for v in args.opponent_speed],
                           motion_profile=args.motion, tracking=args.track,
                           opponent_model=args.opponent_model)

    runner = None
    if args.ray:
        # Deferred: Ray is an optional extra (and a second to import); only --ray needs it.
        try:
            from shunjun_drake.app.sweep_ray import ray_runner
        except ImportError as e:
            raise ConfigError(f"--ray needs Ray ({e}): pip install 'shunjun_drake[ray]'") from e
        runner = ray_runner(args.ray)
    out = Path(args.out)
    bar = tqdm(total=None, unit="bout", file=sys.stderr, desc="sweep")

    def progress(done: int, total: int) -> None:
        if bar.total is None:     # the bouts start: the clock starts after calibrating
            bar.reset(total=total)
        bar.update(done - bar.n)

    try:
        run = run_sweep(load_scenario(args.scenario), options, out, workers=args.workers,
                        runner=runner, resume=args.resume, calibration_file=args.calibration,
                        poses=args.poses, progress=progress, say=bar.write)
    finally:
        bar.close()
    figures = summarize(run.lines, options.techniques, wall_s=run.wall_s, ran=run.ran,
                        workers=args.workers)
    plot = plot_hit_rates(run.lines, options.techniques, out.with_suffix(".png"))
    print(table(run.lines, options.techniques))
    print(f"  {figures['bouts']} bouts ({run.skipped} resumed, {run.ran} fought) in "
          f"{run.wall_s:.0f} s; results {out}, plot {plot}")
    figures.update(results=str(out), plot=str(plot), resumed=run.skipped,
                   calibration=run.calibration, ray=args.ray)
    print(json.dumps(figures))
    return 1 if figures["bout_errors"] else 0

