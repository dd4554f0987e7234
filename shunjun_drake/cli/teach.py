"""`shunjun teach record NAME` / `shunjun teach play NAME`: direct teaching and replay."""

import json

from shunjun_drake.app.teach import teach_play, teach_record
from shunjun_drake.cli.bus_scenario import scenario_with_bus
from shunjun_drake.cli.options import (
    BAUD,
    JOINTS,
    MOTION_NAME,
    PORT,
    SCENARIO,
    InputFile,
    Number,
    OutputFile,
    add_force,
)
from shunjun_drake.robot import JOINT_NAMES

#: The longest recording [s]: ten minutes of moving the arm by hand is plenty.
MAX_RECORD_S = 600.0
#: Recording rates: at least 50 Hz; more than a 5-servo bus at 1.25 Mbaud answers is a typo.
RATE = Number(float, 50.0, 500.0, why="teach reads the arm at >= 50 Hz")


def add_subparser(subparsers, name: str, help: str) -> None:
    p = subparsers.add_parser(name, help=help, description=(
        "Teach a motion by moving the free arm by hand (record), and play it back within "
        "the limits, checked like any plan (play). Ends with one JSON line."))
    sub = p.add_subparsers(dest="teach_command", metavar="ACTION", required=True)
    rec = sub.add_parser("record", help="free the servos and record a motion moved by hand")
    play = sub.add_parser("play", help="play a recorded motion")
    for q in (rec, play):
        q.add_argument("name", type=MOTION_NAME, help="the motion's name (file NAME.npz)")
        q.add_argument("--scenario", type=SCENARIO, default="real",
                       help="scenario with `servos: !IcsServos` (default: real)")
        q.add_argument("--port", type=PORT, default=None, help="serial device or URL")
        q.add_argument("--baud", type=BAUD, default=None, help="ICS baud rate")
    rec.add_argument("--out", type=OutputFile(default=lambda a: f"{a.name}.npz"), default=None,
                     help="where to save it (default: NAME.npz)")
    rec.add_argument("--seconds", type=Number(float, 0.1, MAX_RECORD_S), default=5.0,
                     help="how long to record [s] (default 5)")
    rec.add_argument("--joints", type=JOINTS, default=list(range(len(JOINT_NAMES))),
                     help="joints to free, e.g. 0-4 or 2,4 (default: all; the others hold)")
    rec.add_argument("--rate", type=RATE, default=50.0, help="reads per second (default 50)")
    add_force(rec, "an existing motion file")
    play.add_argument("--file", type=InputFile("taught motion", "record one with `shunjun "
                                               "teach record NAME`"), default=None,
                      help="the motion file (default: NAME.npz)")
    rec.set_defaults(func=_record)
    play.set_defaults(func=_play)


def _record(args) -> int:
    print(json.dumps(teach_record(scenario_with_bus(args), args.name, args.out, duration_s=args.seconds,
                                  joints=args.joints, rate_hz=args.rate, force=args.force)))
    return 0


def _play(args) -> int:
    print(json.dumps(teach_play(scenario_with_bus(args), args.file or f"{args.name}.npz")))
    return 0
