"""`shunjun replay LOG`: play a run log's frames back through the diagram; one JSON line."""

from __future__ import annotations

import argparse
import json
import math

from shunjun_drake.app.replay import TOLERANCE_M, replay
from shunjun_drake.cli.log import LOG_FILE
from shunjun_drake.cli.options import InputFile, OutputFile, add_force
from shunjun_drake.perception import load_detector_config


def add_subparser(subparsers, name: str, help: str) -> None:
    p = subparsers.add_parser(name, help=help, description=(
        "Play the camera frames of a run log back through the same diagram (detector -> "
        "CameraToArm -> strike selector, with the logged robot, calibration, detector "
        "config, rules and servo angles) and check that every detection comes back within "
        f"{TOLERANCE_M * 1e3:g} mm and every decision is the same. Prints them, then one JSON "
        "line with replay_reproduced_rate; exits 1 when something was not reproduced. A log "
        "cut short is replayed up to where it ends."))
    p.add_argument("log", type=LOG_FILE, metavar="LOG", help="the .mcap run log")
    p.add_argument("--detector", type=InputFile("detector config"), default=None,
                   help="DetectorConfig YAML to use instead of the logged one (what would it "
                        "have changed?)")
    p.add_argument("--out", type=OutputFile(), default=None, metavar="PATH.mcap",
                   help="keep the replay's own log (detections and decisions)")
    add_force(p, "--out")
    p.set_defaults(func=_cli)


def _cli(args: argparse.Namespace) -> int:
    config = load_detector_config(args.detector) if args.detector else None
    result = replay(args.log, detector_config=config, out=args.out)
    figures = result.figures()
    print(f"  log:        {figures['log_end']}")
    print(f"  detections: {result.detections_reproduced} of {result.detections} reproduced "
          f"(worst {figures['max_position_error_mm']:.4f} mm)")
    print(f"  decisions:  {result.decisions_reproduced} of {result.decisions} reproduced")
    for m in figures["mismatches"]:
        print(f"    not reproduced: {m}")
    print(json.dumps(figures))
    return 0 if result.rate == 1.0 and not math.isnan(result.rate) else 1
