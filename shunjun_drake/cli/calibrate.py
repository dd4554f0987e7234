"""`shunjun calibrate ...`: solve a calibration, make poses or synthetic samples, collect.

    shunjun calibrate solve SAMPLES -o CALIBRATION [--robust huber|cauchy] [--report DIR] [--html PATH]
    shunjun calibrate poses -o POSES.json [-n 50]
    shunjun calibrate synth -o SAMPLES [-n 50] [--noise-mm 2] [--outliers 0.1]
    shunjun calibrate collect [--scenario sim] -o SAMPLES [--resume] [-n 50]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


def add_subparser(subparsers, name: str = "calibrate", help: str = "") -> None:
    p = subparsers.add_parser(name, help=help, description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="calibrate_command", metavar="ACTION")

    s = sub.add_parser("solve", help="solve the calibration from a samples file")
    s.add_argument("samples", help="samples file (JSON lines) from `calibrate collect`")
    s.add_argument("-o", "--output", required=True, help="calibration YAML to write")
    s.add_argument("--robot", default="nominal",
                   help="the controller's robot model (name or YAML) the samples were taken with")
    s.add_argument("--robust", choices=["huber", "cauchy"], help="robust loss against outliers")
    s.add_argument("--solver", choices=["snopt", "ipopt", "nlopt"], default="snopt")
    s.add_argument("--folds", type=int, default=5, help="k of the k-fold hold-out (0: none)")
    s.add_argument("--noise-mm", type=float, default=2.0, help="expected marker noise per axis")
    s.add_argument("--allow-unobservable", action="store_true",
                   help="warn instead of refusing when the poses leave parameters undetermined")
    s.add_argument("--report", metavar="DIR", help="write residuals.png, report.txt/.json here")
    s.add_argument("--html", metavar="PATH", help="save a Meshcat page of measured vs predicted")
    s.set_defaults(func=_solve)

    g = sub.add_parser("poses", help="generate D-optimal calibration poses")
    g.add_argument("-o", "--output", required=True, help="JSON file of poses [rad]")
    g.add_argument("-n", type=int, default=50)
    g.add_argument("--robot", default="nominal")
    g.add_argument("--seed", type=int, default=0)
    g.set_defaults(func=_poses)

    y = sub.add_parser("synth", help="write a synthetic samples file from the seed's true robot")
    y.add_argument("-o", "--output", required=True)
    y.add_argument("-n", type=int, default=50)
    y.add_argument("--noise-mm", type=float, default=2.0)
    y.add_argument("--outliers", type=float, default=0.0, help="fraction of gross outliers")
    y.add_argument("--seed", type=int, default=0)
    y.set_defaults(func=_synth)

    c = sub.add_parser("collect", help="drive the arm through poses and record samples")
    c.add_argument("--scenario", default="sim",
                   help="scenario: a YAML path or a shipped name (default: sim)")
    c.add_argument("-o", "--output", required=True, help="samples file to write / resume")
    c.add_argument("-n", type=int, default=50, help="number of poses")
    c.add_argument("--resume", action="store_true", help="continue an existing samples file")
    c.add_argument("--seed", type=int, default=0)
    c.set_defaults(func=_collect)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _solve(args: argparse.Namespace) -> int:
    from shunjun_drake.calibration import (
        SolveOptions,
        calibration_from_result,
        read_samples,
        save_calibration,
        solve_calibration,
    )
    from shunjun_drake.calibration.report import text_report, write_report
    from shunjun_drake.robot import resolve_robot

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
        from pydrake.geometry import StartMeshcat

        from shunjun_drake.calibration import samples_to_arrays
        from shunjun_drake.calibration.report import show_in_meshcat
        from shunjun_drake.kinematics import forward_kinematics
        from shunjun_drake.scene.placement import X_WA
        from shunjun_drake.visualization import frame_scene, save_page
        meshcat = StartMeshcat()
        q, m = samples_to_arrays(samples)
        show_in_meshcat(meshcat, result, q, m, X_WA=X_WA)
        tips_A = forward_kinematics(q, robot.lengths3_m, robot.offsets)[0][:, 5]
        frame_scene(meshcat, X_WA=X_WA, points_W=(X_WA @ tips_A.T).T)  # every marker in view
        save_page(meshcat, args.html)
        print(f"wrote {args.html}")
    return 0


def _poses(args: argparse.Namespace) -> int:
    from shunjun_drake.calibration import generate_poses
    from shunjun_drake.robot import resolve_robot
    ps = generate_poses(args.n, robot=resolve_robot(args.robot), rng=np.random.default_rng(args.seed))
    Path(args.output).write_text(json.dumps({"q_rad": ps.q.tolist(),
                                             "condition_number": ps.condition_number}))
    print(f"{args.n} poses from {ps.candidates} feasible candidates; condition number "
          f"{ps.condition_number:.1f}; wrote {args.output}")
    return 0


def _synth(args: argparse.Namespace) -> int:
    from shunjun_drake.calibration import SamplesHeader, generate_poses, write_samples
    from shunjun_drake.calibration.synthetic import make_synthetic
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
    from shunjun_drake.app.collect import collect_samples
    collect_samples(args.scenario, args.output, n=args.n, resume=args.resume, seed=args.seed,
                    progress=lambda i, n, msg: print(f"[{i}/{n}] {msg}", file=sys.stderr,
                                                     flush=True))
    return 0
