"""Checked command-line values: the argparse ``type=`` of every option of `shunjun`.

Each value an option takes is checked where argparse reads it, so a bad number,
name, list or path is refused before any work starts, by argparse's own error
(exit 2, one line naming the option). Numbers are finite and inside a stated
range; lists are checked item by item against an enumeration; input paths exist
and are what is wanted (a file or a folder); output paths have an existing parent
folder and are not the wrong kind. Whether an output would replace a user's file
depends on ``--force`` (and ``--resume``), which argparse reads in any order, so
that check runs once the whole command line is parsed: :func:`check_outputs`,
called by ``cli.main`` before the command's function.

``tests/test_cli_options.py`` walks the parsers and tries every option of every
command against the bounds declared here; an option whose type is not one of
these classes fails that test.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path

from shunjun_drake.calibration.solver import MIN_SAMPLES
from shunjun_drake.errors import ServoValueError, ShunjunError
from shunjun_drake.ics.protocol import BAUDRATES, check_id
from shunjun_drake.resources import scenario_path, shipped_scenarios
from shunjun_drake.robot import NAMED_ROBOTS


class Parser(argparse.ArgumentParser):
    """argparse's parser, whose error is one line (exit 2): the command, the option and
    what is wrong with its value, and where the usage is."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (usage: `{self.prog} --help`)\n")


class Number:
    """An int or a finite float in [lo, hi]; either end may be open (excluded) or absent.

    Args:
        kind: int or float.
        lo, hi: the bounds (None: unbounded on that side).
        lo_open, hi_open: exclude the bound itself.
        also: values accepted outside the range (e.g. 0 meaning "none").
        why: a few words on where the range comes from, for the error.
    """

    def __init__(self, kind: type, lo: float | None = None, hi: float | None = None, *,
                 lo_open: bool = False, hi_open: bool = False, also: Sequence = (),
                 why: str = ""):
        self.kind, self.lo, self.hi = kind, lo, hi
        self.lo_open, self.hi_open, self.also, self.why = lo_open, hi_open, tuple(also), why

    def range_text(self) -> str:
        parts = []
        if self.lo is not None:
            parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi is not None:
            parts.append(f"{'<' if self.hi_open else '<='} {self.hi:g}")
        text = ("an integer" if self.kind is int else "a finite number") + (
            " " + " and ".join(parts) if parts else "")
        if self.also:
            text += " (or " + ", ".join(f"{v:g}" for v in self.also) + ")"
        return text

    def contains(self, v: float) -> bool:
        """Whether the (already parsed, finite) value is accepted."""
        if v in self.also:
            return True
        if self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo)):
            return False
        return not (self.hi is not None and (v > self.hi or (self.hi_open and v == self.hi)))

    def __call__(self, text: str):
        try:
            v = self.kind(text)
        except (TypeError, ValueError):
            v = math.nan
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not {self.range_text()}")
        if not self.contains(v):
            raise argparse.ArgumentTypeError(
                f"{text} is outside the range: expected {self.range_text()}"
                + (f" ({self.why})" if self.why else ""))
        return v


class ServoId(Number):
    """An ICS servo ID, checked (and explained) by ics.protocol.check_id."""

    def __init__(self):
        super().__init__(int, 0, 31)

    def __call__(self, text: str) -> int:
        try:
            return check_id(int(text))
        except ValueError as e:  # not an integer, or check_id's ServoValueError
            raise argparse.ArgumentTypeError(
                str(e) if isinstance(e, ServoValueError) else
                f"{text!r} is not a servo ID: ICS IDs are integers 0..31") from None


class BaudRate:
    """One of the baud rates an ICS servo can be set to (ics.protocol.BAUDRATES)."""

    def __init__(self, rates: Sequence[int]):
        self.rates = tuple(rates)

    def __call__(self, text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v not in self.rates:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not an ICS baud rate; choose one of "
                f"{', '.join(map(str, self.rates))}")
        return v


#: The most items one range of a CommaList (e.g. seeds 0-999) may span.
MAX_RANGE_ITEMS = 10_000


class CommaList:
    """A non-empty comma-separated list without repeats; each item one of `choices`
    (when given) and converted by `item` (when given, e.g. a Number)."""

    def __init__(self, choices: Sequence[str] | None = None, *, item: Callable | None = None,
                 ranges: bool = False, what: str = "item"):
        self.choices = tuple(choices) if choices is not None else None
        self.item, self.ranges, self.what = item, ranges, what

    def _items(self, text: str) -> list:
        out = []
        for part in (p.strip() for p in text.split(",")):
            if not part:
                raise argparse.ArgumentTypeError(
                    f"{text!r} has an empty {self.what}; give e.g. " + self.example())
            if self.ranges and "-" in part.lstrip("-"):
                a, b = (self._one(x) for x in part.split("-", 1))
                if b < a:
                    raise argparse.ArgumentTypeError(f"{part!r} is an empty range (write "
                                                     f"the smaller {self.what} first)")
                if b - a >= MAX_RANGE_ITEMS:
                    raise argparse.ArgumentTypeError(
                        f"{part!r} spans {b - a + 1} {self.what}s; at most "
                        f"{MAX_RANGE_ITEMS} in one range")
                out += list(range(a, b + 1))
            else:
                out.append(self._one(part))
        return out

    def _one(self, part: str):
        if self.choices is not None and part not in self.choices:
            raise argparse.ArgumentTypeError(
                f"{part!r} is not a {self.what}; choose from {', '.join(self.choices)}")
        if self.item is not None:
            return self.item(part)
        return part

    def example(self) -> str:
        if self.choices:
            return ",".join(self.choices[:2])
        return "0,1,2" if self.item is not None else "a,b"

    def __call__(self, text: str) -> list:
        items = self._items(text)
        repeated = sorted({str(i) for i in items if items.count(i) > 1})
        if repeated:
            raise argparse.ArgumentTypeError(f"{text!r} lists {', '.join(repeated)} more than once")
        return items


class Name:
    """A name that becomes part of a file name: letters, digits, _ and -, at most 64."""

    def __init__(self, what: str, becomes: str):
        self.what, self.becomes = what, becomes

    def __call__(self, text: str) -> str:
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", text):
            raise argparse.ArgumentTypeError(f"{self.what} {text!r}: use letters, digits, _ "
                                             f"and - (it names the file {self.becomes})")
        return text


class Text:
    """Free text that must not be empty (a serial device or URL)."""

    def __init__(self, what: str):
        self.what = what

    def __call__(self, text: str) -> str:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"an empty {self.what}")
        return text


# ------------------------------------------------------------------------------ paths

def _path(text: str) -> Path:
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path")
    return Path(text)


def _parent_problem(path: Path) -> str | None:
    parent = path.parent
    if not parent.exists():
        return f"the folder {os.fspath(parent)!r} does not exist; create it first"
    if not parent.is_dir():
        return f"{os.fspath(parent)!r} is a file, not a folder"
    return None


class InputFile:
    """An existing file (not a folder); `hint` says how to make one."""

    def __init__(self, what: str = "file", hint: str = ""):
        self.what, self.hint = what, hint

    def __call__(self, text: str) -> str:
        p = _path(text)
        if p.is_dir():
            raise argparse.ArgumentTypeError(f"{text!r} is a folder; expected a {self.what}")
        if not p.is_file():
            raise argparse.ArgumentTypeError(f"{self.what} {text!r} does not exist"
                                             + (f"; {self.hint}" if self.hint else ""))
        return text


class InputFolder(InputFile):
    """An existing folder (not a file)."""

    def __call__(self, text: str) -> str:
        p = _path(text)
        if p.is_file():
            raise argparse.ArgumentTypeError(f"{text!r} is a file; expected a {self.what}")
        if not p.is_dir():
            raise argparse.ArgumentTypeError(f"{self.what} {text!r} does not exist"
                                             + (f"; {self.hint}" if self.hint else ""))
        return text


class NameOrFile:
    """A shipped name (`names()`) or the path of an existing file.

    Args:
        names: the shipped names.
        resolve: maps a value to its file and raises ShunjunError when there is
            none (None: a value is one of `names` or an existing file).
    """

    def __init__(self, what: str, names: Callable[[], Sequence[str]],
                 resolve: Callable[[str], Path] | None = None):
        self.what, self.names, self.resolve = what, names, resolve

    def __call__(self, text: str) -> str:
        if self.resolve is not None:
            try:
                self.resolve(text)
                return text
            except ShunjunError:
                pass
        elif text in self.names():
            return text
        p = _path(text)
        if p.is_file():
            return text
        if p.is_dir():
            problem = f"{text!r} is a folder"
        elif not p.parent.is_dir():
            problem = f"the folder {os.fspath(p.parent)!r} does not exist"
        else:
            problem = f"{text!r} is neither a file nor a shipped {self.what}"
        raise argparse.ArgumentTypeError(f"{problem}; expected a {self.what} file or one of "
                                         f"{', '.join(self.names())}")


class OutputFile:
    """A file to write: its folder exists and it is not a folder.

    Replacing an existing file needs ``--force`` (or ``--resume`` when
    `resumable`); :func:`check_outputs` checks that, and the `siblings` written
    beside it (suffixes, e.g. ``.dot``). `default` computes the path from the other
    options when the option is not given.
    """

    def __init__(self, *, siblings: Sequence[str] = (), resumable: bool = False,
                 default: Callable[[argparse.Namespace], str] | None = None):
        self.siblings, self.resumable, self.default = tuple(siblings), resumable, default

    def __call__(self, text: str) -> str:
        p = _path(text)
        if p.is_dir():
            raise argparse.ArgumentTypeError(f"{text!r} is a folder; expected a file name")
        problem = _parent_problem(p)
        if problem:
            raise argparse.ArgumentTypeError(problem)
        return text

    def existing(self, value: str) -> list[Path]:
        """The files writing `value` would replace."""
        p = Path(value)
        return [f for f in [p] + [p.with_suffix(s) for s in self.siblings] if f.exists()]


class OutputFolder:
    """A folder to write into (created if missing): its parent exists and it is not a file.

    `writes` are the names (or glob patterns) written there; a folder already
    holding one needs ``--force`` when `replace` (else it is refused).
    """

    def __init__(self, writes: Sequence[str], *, replace: bool = True):
        self.writes, self.replace = tuple(writes), replace

    def __call__(self, text: str) -> str:
        p = _path(text)
        if p.exists() and not p.is_dir():
            raise argparse.ArgumentTypeError(f"{text!r} is a file; expected a folder")
        problem = None if p.is_dir() else _parent_problem(p)
        if problem:
            raise argparse.ArgumentTypeError(problem)
        return text

    def existing(self, value: str) -> list[Path]:
        p = Path(value)
        return sorted({f for pattern in self.writes for f in p.glob(pattern)}) if p.is_dir() else []


# ------------------------------------------------------------------ the commands' values

#: A seed of numpy's random generator.
SEED = Number(int, 0, 2**32 - 1, why="numpy's classic seed range")
#: Poses (and samples) of a calibration: the solve needs MIN_SAMPLES for its 15 parameters.
POSES = Number(int, MIN_SAMPLES, why="the calibration's minimum for its 15 parameters")
#: A probability or a fraction.
PROBABILITY = Number(float, 0.0, 1.0)
#: An ICS servo ID.
SERVO_ID = ServoId()
#: An ICS baud rate.
BAUD = BaudRate(BAUDRATES)
#: Comma-separated servo IDs and ranges, e.g. 0-31 or 0,1,2.
SERVO_IDS = CommaList(item=SERVO_ID, ranges=True, what="servo ID")
#: A serial device or pyserial URL.
PORT = Text("serial device or URL")
#: A scenario file or a shipped scenario name.
SCENARIO = NameOrFile("scenario", shipped_scenarios, resolve=scenario_path)
#: A robot YAML file or a shipped robot name.
ROBOT = NameOrFile("robot", lambda: sorted(NAMED_ROBOTS))
#: The strikes' tip speed at contact (PlannerOptions.contact_speed_m_s's bounds) [m/s].
CONTACT_SPEED = Number(float, 0.0, 5.0, why="0 is the rest-to-rest touch; the arm's "
                       "joints reach at most a few m/s at the tip")
#: A taught motion's name (it names its file NAME.npz).
MOTION_NAME = Name("motion name", "NAME.npz")
#: Joint indices, e.g. 0-4 or 2,4.
JOINTS = CommaList(item=Number(int, 0, 4), ranges=True, what="joint index")


# ------------------------------------------------------------------ after the parse

def _walk(parser: argparse.ArgumentParser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _walk(sub)


def mark_parsers(parser: argparse.ArgumentParser) -> None:
    """Let every parser of the tree record itself in the namespace it parses, so
    :func:`check_outputs` knows which command's options were given."""
    for p in _walk(parser):
        p.set_defaults(_parser=p)


def check_outputs(args: argparse.Namespace) -> None:
    """Refuse (argparse's error, exit 2) outputs that would replace a user's files
    without ``--force``; fill in computed default paths."""
    parser = getattr(args, "_parser", None)
    if parser is None:
        return
    force = getattr(args, "force", False)
    has_force = any("--force" in a.option_strings for a in parser._actions)
    for action in parser._actions:
        kind = action.type
        if not isinstance(kind, (OutputFile, OutputFolder)):
            continue
        option = "/".join(action.option_strings) or action.dest
        value = getattr(args, action.dest, None)
        if value is None and isinstance(kind, OutputFile) and kind.default is not None:
            value = kind.default(args)
            try:
                kind(value)
            except argparse.ArgumentTypeError as e:
                parser.error(f"argument {option}: (default {value}) {e}")
            setattr(args, action.dest, value)
        if value is None or force:
            continue
        found = kind.existing(value)
        if not found or (isinstance(kind, OutputFile) and kind.resumable
                         and getattr(args, "resume", False)):
            continue
        names = ", ".join(os.fspath(f) for f in found[:3]) + (
            f" and {len(found) - 3} more" if len(found) > 3 else "")
        if isinstance(kind, OutputFolder):
            what = f"{value!r} already holds {names}"
        else:
            what = f"{names} exist{'s' if len(found) == 1 else ''}"
        if isinstance(kind, OutputFile) and kind.resumable:
            todo = "pass --resume to continue it, --force to replace it, or choose another path"
        elif has_force and (isinstance(kind, OutputFile) or kind.replace):
            todo = "pass --force to replace, or choose another path"
        else:
            todo = "choose a new folder or delete them first"
        parser.error(f"argument {option}: {what}; {todo}")


def add_contact_speed(parser: argparse.ArgumentParser) -> None:
    """The ``--contact-speed`` of the commands that plan strikes (None: the planner's)."""
    parser.add_argument("--contact-speed", type=CONTACT_SPEED, default=None, metavar="M_S",
                        help="tip speed the shinai meets the target at [m/s] (default 1.5, "
                             "a strike; 0: the rest-to-rest touch)")


def add_force(parser: argparse.ArgumentParser, what: str = "the output files") -> None:
    """The ``--force`` that lets :func:`check_outputs` replace existing outputs."""
    parser.add_argument("--force", action="store_true", help=f"replace {what} when present")
