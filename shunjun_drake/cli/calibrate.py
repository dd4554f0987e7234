"""`shunjun calibrate ...`: solve a calibration, make poses or synthetic samples, collect.

    shunjun calibrate solve SAMPLES -o CALIBRATION [--robust huber|cauchy] [--report DIR] [--html PATH]
    shunjun calibrate poses -o POSES.json [-n 50]
    shunjun calibrate synth -o SAMPLES [-n 50] [--noise-mm 2] [--outliers 0.1]
    shunjun calibrate collect [--scenario sim] -o SAMPLES [--resume] [-n 50]

An existing output is replaced only with --force (collect: continued with --resume).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

import numpy as np
from pydrake.geometry import StartMeshcat

from shunjun_drake.app.collect import collect_samples
from shunjun_drake.app.hil import emulated
from shunjun_drake.atomic import write_text
from shunjun_drake.calibration.io import calibration_from_result, save_calibration
from shunjun_drake.calibration.poses import generate_poses
from shunjun_drake.calibration.report import REPORT_FILES, show_in_meshcat, text_report, write_report
from shunjun_drake.calibration.samples import SamplesHeader, read_samples, samples_to_arrays, write_samples
from shunjun_drake.calibration.solver import MIN_SAMPLES, SolveOptions, solve_calibration
from shunjun_drake.calibration.synthetic import make_synthetic
from shunjun_drake.cli.log import add_log_options, run_log
from shunjun_drake.cli.options import (
    POSES,
    PROBABILITY,
    ROBOT,
    SCENARIO,
    SEED,
    InputFile,
    Number,
    OutputFile,
    OutputFolder,
    add_force,
)
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.robot import resolve_robot
from shunjun_drake.scene.placement import X_WA
from shunjun_drake.station.scenario import load_scenario
from shunjun_drake.visualization import frame_scene, save_page

log = logging.getLogger(__name__)

POSES_HELP = (f"number of poses (at least {MIN_SAMPLES}, the solve's minimum; about 50 "
              f"recommended)")
#: Marker noise beyond this is a wrong unit, not a camera [mm].
MAX_NOISE_MM = 100.0
SAMPLES_FILE = InputFile("samples file", "record one with `shunjun calibrate collect -o FILE`")


def add_subparser(subparsers, name: str = "calibrate", help: str = "") -> None:
    p = subparsers.add_parser(name, help=help, description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="calibrate_command", metavar="ACTION")
    robot = dict(type=ROBOT, default="nominal", help="robot name or YAML")

    s = sub.add_parser("solve", help="solve the calibration from a samples file")
    s.add_argument("samples", type=SAMPLES_FILE,
                   help="samples file (JSON lines) from `calibrate collect`")
    s.add_argument("-o", "--output", required=True, type=OutputFile(),
                   help="calibration YAML to write")
    s.add_argument("--robot", **{**robot, "help": "the controller's robot model (name or YAML) "
                                                 "the samples were taken with"})
    s.add_argument("--robust", choices=["huber", "cauchy"], help="robust loss against outliers")
    s.add_argument("--solver", choices=["snopt", "ipopt", "nlopt"], default="snopt")
    s.add_argument("--folds", type=Number(int, 2, also=(0,), why="k-fold needs k >= 2"),
                   default=5, help="k of the k-fold hold-out (0: none)")
    s.add_argument("--noise-mm", type=Number(float, 0.0, MAX_NOISE_MM, lo_open=True),
                   default=2.0, help="expected marker noise per axis [mm]")
    s.add_argument("--allow-unobservable", action="store_true",
                   help="warn instead of refusing when the poses leave parameters undetermined")
    s.add_argument("--report", metavar="DIR", type=OutputFolder(REPORT_FILES),
                   help="write residuals.png, report.txt/.json here")
    s.add_argument("--html", metavar="PATH", type=OutputFile(),
                   help="save a Meshcat page of measured vs predicted")
    add_force(s)
    s.set_defaults(func=_solve)

    g = sub.add_parser("poses", help="generate D-optimal calibration poses")
    g.add_argument("-o", "--output", required=True, type=OutputFile(),
                   help="JSON file of poses [rad]")
    g.add_argument("-n", type=POSES, default=50, help=POSES_HELP)
    g.add_argument("--robot", **robot)
    g.add_argument("--seed", type=SEED, default=0)
    add_force(g)
    g.set_defaults(func=_poses)

    y = sub.add_parser("synth", help="write a synthetic samples file from the seed's true robot")
    y.add_argument("-o", "--output", required=True, type=OutputFile(),
                   help="samples file to write")
    y.add_argument("-n", type=POSES, default=50, help=POSES_HELP)
    y.add_argument("--noise-mm", type=Number(float, 0.0, MAX_NOISE_MM), default=2.0,
                   help="marker noise per axis [mm]")
    y.add_argument("--outliers", type=PROBABILITY, default=0.0, help="fraction of gross outliers")
    y.add_argument("--seed", type=SEED, default=0)
    add_force(y)
    y.set_defaults(func=_synth)

    c = sub.add_parser("collect", help="drive the arm through poses and record samples")
    c.add_argument("--scenario", type=SCENARIO, default="sim",
                   help="scenario: a YAML path or a shipped name (default: sim)")
    c.add_argument("-o", "--output", required=True, type=OutputFile(resumable=True),
                   help="samples file to write / resume")
    c.add_argument("-n", type=POSES, default=50, help=POSES_HELP)
    c.add_argument("--seed", type=SEED, default=0, help="seed of the generated poses")
    existing = c.add_mutually_exclusive_group()
    existing.add_argument("--resume", action="store_true",
                          help="continue an existing samples file (same -n and --seed)")
    add_force(existing, "the samples file")
    add_log_options(c)
    c.set_defaults(func=_collect)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _solve(args: argparse.Namespace) -> int:
    robot = resolve_robot(args.robot)
    header, samples = read_samples(args.samples, robot=robot.name)
    log.info("read %d samples from %s (robot %s, camera %s)", len(samples), args.samples,
             header.robot, header.camera)
    options = SolveOptions(robust=args.robust, solver=args.solver, holdout_folds=args.folds,
                           noise_m=args.noise_mm * 1e-3,
                           require_observable=not args.allow_unobservable)
    log.info("solving (%s%s, %d-fold hold-out)...", args.solver,
             f", {args.robust} loss" if args.robust else "", args.folds)
    result = solve_calibration(samples, robot=robot, options=options)
    calib = calibration_from_result(result, robot, samples_file=args.samples)
    save_calibration(calib, args.output)
    print(text_report(result))
    print(f"wrote {args.output}")
    if args.report:
        for path in write_report(result, args.report):
            print(f"wrote {path}")
    if args.html:
        meshcat = StartMeshcat()
        q, m = samples_to_arrays(samples)
        show_in_meshcat(meshcat, result, q, m, X_WA=X_WA)
        tips_A = forward_kinematics(q, robot.lengths3_m, robot.offsets)[0][:, 5]
        frame_scene(meshcat, X_WA=X_WA, points_W=(X_WA @ tips_A.T).T)  # every marker in view
        save_page(meshcat, args.html)
        print(f"wrote {args.html}")
    return 0


def _poses(args: argparse.Namespace) -> int:
    ps = generate_poses(args.n, robot=resolve_robot(args.robot), rng=np.random.default_rng(args.seed))
    write_text(args.output, json.dumps({"q_rad": ps.q.tolist(),
                                        "condition_number": ps.condition_number}))
    print(f"{args.n} poses from {ps.candidates} feasible candidates; condition number "
          f"{ps.condition_number:.1f}; wrote {args.output}")
    return 0


def _synth(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(args.seed)
    q = generate_poses(args.n, rng=rng).q
    data = make_synthetic(q, rng, noise_m=args.noise_mm * 1e-3, outlier_fraction=args.outliers)
    write_samples(args.output, SamplesHeader(robot="nominal", camera="synthetic",
                                             note="seed_measured truth, seed camera map"),
                  data.samples())
    print(f"wrote {len(q)} synthetic samples to {args.output}"
          + (f"; outliers {data.outliers.tolist()}" if len(data.outliers) else ""))
    return 0


def _collect(args: argparse.Namespace) -> int:
    # `port: emulator` (the hil scenario): the emulator is started for the collection
    with emulated(load_scenario(args.scenario), args.scenario) as scenario, \
            run_log(args, "calibrate collect"):
        collect_samples(args.scenario, args.output, n=args.n, resume=args.resume,
                        seed=args.seed, overwrite=args.force, scenario=scenario,
                        progress=lambda i, n, msg: print(f"[{i}/{n}] {msg}", file=sys.stderr,
                                                         flush=True))
    return 0
