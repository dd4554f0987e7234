"""`shunjun log summary LOG`, and the `--log`/`--no-log` options of the commands that drive the robot.

Every run that drives the robot (`demo`, `run`, `calibrate collect`) writes one
MCAP run log (shunjun_drake.runlog): `--log PATH`, or by default
``<log folder>/<command>-<UTC time>.mcap`` in ``$SHUNJUN_LOG_DIR``, else
``$XDG_STATE_HOME/shunjun/logs`` (``~/.local/state/shunjun/logs``) -- not the
working folder, which a command leaves as it was; `--no-log` writes none.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import sys
import time
from pathlib import Path

from shunjun_drake.atomic import write_text
from shunjun_drake.cli.options import InputFile, OutputFile, add_force
from shunjun_drake.runlog.reader import read_log
from shunjun_drake.runlog.summary import summarize, summary_table
from shunjun_drake.runlog.topics import foxglove_layout
from shunjun_drake.runlog.writer import open_run_log

log = logging.getLogger(__name__)

#: Where run logs go when --log is not given (see the module docstring).
LOG_DIR_VARIABLE = "SHUNJUN_LOG_DIR"
LOG_FILE = InputFile("run log", "runs that drive the robot write one (--log PATH)")


def add_log_options(parser: argparse.ArgumentParser) -> None:
    """`--log PATH` and `--no-log` (replacing an existing PATH needs --force, added here when
    the command has none)."""
    if not any("--force" in a.option_strings for a in parser._actions):
        add_force(parser, "the run log")
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--log", type=OutputFile(), default=None, metavar="PATH.mcap",
                   help=f"the run's MCAP log (default <command>-<UTC time>.mcap in "
                        f"${LOG_DIR_VARIABLE}, else ~/.local/state/shunjun/logs)")
    g.add_argument("--no-log", action="store_true", help="write no run log")


def log_folder() -> Path:
    """Where run logs go by default (see the module docstring)."""
    if os.environ.get(LOG_DIR_VARIABLE):
        return Path(os.environ[LOG_DIR_VARIABLE])
    state = os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state"
    return Path(state) / "shunjun" / "logs"


def default_log_path(command: str) -> Path:
    folder = log_folder()
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    name = f"{command.replace(' ', '-')}-{stamp}"
    path = folder / f"{name}.mcap"
    k = 1
    while path.exists():
        path, k = folder / f"{name}-{k}.mcap", k + 1
    return path


@contextlib.contextmanager
def run_log(args: argparse.Namespace, command: str):
    """The run's log, open and active for the command's work (None with --no-log); says
    where it is (INFO) when the command ends well (an error stays the one line it is)."""
    if getattr(args, "no_log", False):
        yield None
        return
    path = Path(args.log) if getattr(args, "log", None) else default_log_path(command)
    with open_run_log(path, command=command, overwrite=getattr(args, "force", False),
                      info={"argv": sys.argv[1:]}) as runlog:
        yield runlog
    log.info("run log: %s", path)


def add_subparser(subparsers, name: str, help: str) -> None:
    p = subparsers.add_parser(name, help=help, description=(
        "Read run logs (MCAP) that `demo`, `run` and `calibrate collect` write."))
    sub = p.add_subparsers(dest="log_command", metavar="ACTION")
    s = sub.add_parser("summary", help="a table of the run, then one JSON line",
                       description="A table of the run in LOG (duration, frames, detections per "
                                   "kind, decisions, plans, strikes and outcomes, bus health, "
                                   "errors), then the same as one JSON line. A log cut short is "
                                   "read up to where it ends.")
    s.add_argument("log", type=LOG_FILE, metavar="LOG", help="the .mcap run log")
    s.set_defaults(func=_summary)
    lay = sub.add_parser("layout", help="where the shipped Foxglove layout is (or copy it: -o)",
                         description="The Foxglove layout for run logs: import it in Foxglove "
                                     "(Layouts > Import from file) after opening a log.")
    lay.add_argument("-o", "--output", type=OutputFile(), default=None,
                     help="copy the layout here")
    add_force(lay, "--output")
    lay.set_defaults(func=_layout)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _layout(args: argparse.Namespace) -> int:
    layout = foxglove_layout()
    if args.output:
        write_text(args.output, layout.read_text())
        print(args.output)
    else:
        print(layout)
    return 0


def _summary(args: argparse.Namespace) -> int:
    figures = summarize(read_log(args.log))
    for line in summary_table(figures):
        print(line)
    print(json.dumps(figures))
    return 0
