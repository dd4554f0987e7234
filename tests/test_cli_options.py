"""Every value option of every `shunjun` command refuses bad input before any work starts.

The table is derived from the parsers themselves (``build_parser()``): each option's
``type`` is one of ``shunjun_drake.cli.options``'s classes, and each class has its
cases -- a number at 0, negative, NaN, inf and beyond its declared range; a list
empty, repeated or off its enumeration; a path at a missing folder, an existing file
and a folder. An option whose type is none of them fails the table, so a new option
is covered (or noticed) without editing this file.

A value the type accepts is only parsed. A value it refuses is run through
``cli.main`` in-process with every command's function replaced by a tripwire: the
answer must be exit 1 or 2 and one line on stderr naming the option, no file written,
no serial port opened, well under a second.
"""

import argparse
import collections
import math
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import serial

import shunjun_drake.cli as cli
from shunjun_drake.calibration.solver import MIN_SAMPLES
from shunjun_drake.cli import options as O
from shunjun_drake.ics.protocol import BAUDRATES, check_id
from shunjun_drake.robot import NAMED_ROBOTS

#: Most CPU a refusal may take [s] (they take milliseconds; CPU time, not the wall clock,
#: so that a busy machine does not fail it; the work itself is caught by WorkStarted).
MAX_REFUSAL_S = 1.0


class WorkStarted(Exception):
    """A command's function was called: the refusal came too late."""


def _tripwire(args):
    raise WorkStarted(args)


@dataclass
class Case:
    command: tuple          # ("calibrate", "solve")
    action: argparse.Action
    kind: str               # what was tried, e.g. "number: nan"
    argv: list              # the whole command line
    refused: bool           # what the option's declared type says should happen

    @property
    def option(self) -> str:
        return "/".join(self.action.option_strings) or self.action.dest

    def __str__(self) -> str:
        return f"`shunjun {' '.join(self.argv)}` ({self.kind})"


def leaves(parser, path=()):
    """(command path, parser) of every parser that runs a command (has no subcommands)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for a in subs:
        for name, sub in a.choices.items():
            yield from leaves(sub, path + (name,))
    if not subs:
        yield path, parser


def value_actions(parser):
    return [a for a in parser._actions if a.nargs != 0
            and not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))]


def has_force(parser) -> bool:
    return any("--force" in a.option_strings for a in parser._actions)


# ------------------------------------------------------------------------ the values

class Paths:
    """The places path options are tried at, inside tmp (the working directory)."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.file = tmp / "existing.txt"
        self.file.write_text("a user's file\n")
        self.folder = tmp / "a_folder"
        self.folder.mkdir()
        self.missing = tmp / "missing_folder" / "out.txt"
        self._fresh = 0

    def fresh(self, suffix=".out") -> str:
        self._fresh += 1
        return str(self.tmp / f"fresh{self._fresh}{suffix}")

    def holding(self, writes) -> str:
        """A folder holding one file of each name (or glob pattern) in `writes`."""
        folder = self.tmp / ("holding_" + "_".join(w.replace("*", "x") for w in writes))
        folder.mkdir(exist_ok=True)
        for w in writes:
            (folder / w.replace("*", "000000")).write_text("earlier\n")
        return str(folder)


def _text(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(float(x))


def number_accepts(t: O.Number, text: str) -> bool:
    """The declared range, read independently of Number.__call__."""
    try:
        v = float(text)
    except ValueError:
        return False
    if not math.isfinite(v) or (t.kind is int and not text.lstrip("-").isdigit()):
        return False
    if v in t.also:
        return True
    above = t.lo is None or v > t.lo or (v == t.lo and not t.lo_open)
    below = t.hi is None or v < t.hi or (v == t.hi and not t.hi_open)
    return above and below


def valid_value(action, paths: Paths) -> str:
    """A value every check passes, for the arguments a case does not try."""
    t = action.type
    if action.choices is not None and not isinstance(t, O.Number):
        return str(list(action.choices)[0])
    if isinstance(t, O.Number):
        if action.default is not None and not isinstance(action.default, str):
            return str(action.default)
        lo = 0 if t.lo is None else t.lo
        return str(lo + 1 if t.lo_open else lo)
    if isinstance(t, O.BaudRate):
        return str(t.rates[0])
    if isinstance(t, O.CommaList):
        return t.example()
    if isinstance(t, O.Text):
        return "text"
    if isinstance(t, O.Name):
        return "a_name"
    if isinstance(t, O.InputFolder):
        return str(paths.folder)
    if isinstance(t, (O.InputFile, O.NameOrFile)):
        return str(paths.file) if isinstance(t, O.InputFile) else t.names()[0]
    if isinstance(t, O.OutputFile):
        return paths.fresh()
    if isinstance(t, O.OutputFolder):
        return str(paths.tmp / "new_folder")
    raise AssertionError(f"no valid value known for {action}")


def tries(action, parser, paths: Paths):
    """(what, value, refused, extra arguments) to try for one option, from its type.

    Raises:
        LookupError: the option's type is not one of cli.options' checks.
    """
    t = action.type
    force = has_force(parser)
    if isinstance(t, O.Number):
        values = ["0", "-1", "nan", "inf", "-inf", "1e400", "ten"]
        if t.kind is int:
            values.append("1.5")
        for bound, step in ((t.lo, -1), (t.hi, +1)):
            if bound is not None:
                values += [_text(bound), _text(bound + step), _text(bound + step * 1e-3)]
        for v in dict.fromkeys(values):
            yield f"number {v}", v, not number_accepts(t, v), []
    elif isinstance(t, O.BaudRate):
        for v in ("0", "-1", "nan", "inf", "115201", "9600", str(max(t.rates) + 1)):
            yield f"baud {v}", v, True, []
        for v in t.rates:
            yield f"baud {v}", str(v), False, []
    elif isinstance(t, O.CommaList):
        for v in (",", "", " , "):
            yield f"list {v!r}", v, True, []
        first = t.choices[0] if t.choices else ("0" if t.item else "a")
        yield "list with a repeat", f"{first},{first}", True, []
        if t.choices:
            yield "list item off the enumeration", f"{first},nope", True, []
            yield "list of every choice", ",".join(t.choices), False, []
        if t.item is not None:
            for v in ("99", "-1", "nan", "32", "x", "1.5"):
                # Refused unless the item's own declared range holds it (a seed may be 99).
                bad = not (isinstance(t.item, O.Number) and number_accepts(t.item, v))
                yield f"list item {v}", f"0,{v}", bad, []
            if t.ranges:
                yield "empty range", "5-2", True, []
                top = int(t.item.hi) if getattr(t.item, "hi", None) is not None else 31
                top = min(top, O.MAX_RANGE_ITEMS - 1)
                yield "range", f"0-{top}", False, []
                yield "range too long", f"0-{O.MAX_RANGE_ITEMS}", True, []
    elif isinstance(t, O.Text):
        for v in ("", "  "):
            yield f"text {v!r}", v, True, []
        yield "text", "/dev/ttyUSB0", False, []
    elif isinstance(t, O.Name):
        for v in ("", "a/b", "../x", "x" * 65, "a b"):
            yield f"name {v!r}", v, True, []
        yield "name", "wave-1_b", False, []
    elif isinstance(t, O.NameOrFile):
        yield "unknown name", "no_such_name", True, []
        yield "missing folder", str(paths.missing), True, []
        yield "a folder", str(paths.folder), True, []
        yield "an existing file", str(paths.file), False, []
        for name in t.names():
            yield f"name {name}", name, False, []
    elif isinstance(t, O.InputFolder):
        yield "missing folder", str(paths.missing.parent), True, []
        yield "a file", str(paths.file), True, []
        yield "an existing folder", str(paths.folder), False, []
    elif isinstance(t, O.InputFile):
        yield "missing folder", str(paths.missing), True, []
        yield "a folder", str(paths.folder), True, []
        yield "an existing file", str(paths.file), False, []
    elif isinstance(t, O.OutputFile):
        assert force, "a command writing a file offers --force to replace it"
        yield "missing folder", str(paths.missing), True, []
        yield "a folder", str(paths.folder), True, []
        yield "empty path", "", True, []
        yield "an existing file", str(paths.file), True, []
        yield "an existing file, --force", str(paths.file), False, ["--force"]
        if t.resumable:
            yield "an existing file, --resume", str(paths.file), False, ["--resume"]
        for suffix in t.siblings:
            beside = Path(paths.fresh(".svg"))
            beside.with_suffix(suffix).write_text("earlier\n")
            yield f"an existing {suffix} beside it", str(beside), True, []
        yield "a new file", paths.fresh(), False, []
    elif isinstance(t, O.OutputFolder):
        yield "missing parent folder", str(paths.missing), True, []
        yield "a file", str(paths.file), True, []
        full = paths.holding(t.writes)
        yield "a folder holding its files", full, True, []
        if t.replace:
            assert force, "a command replacing files in a folder offers --force"
            yield "a folder holding its files, --force", full, False, ["--force"]
        yield "an empty folder", str(paths.folder), False, []
        yield "a new folder", str(paths.tmp / "new_folder"), False, []
    elif action.choices is not None:
        yield "off the choices", "nope", True, []
        for c in action.choices:
            yield f"choice {c}", str(c), False, []
    else:
        raise LookupError(f"type {t!r} is not one of shunjun_drake.cli.options' checks")


def build_cases(parser, paths: Paths) -> tuple[list[Case], list[str]]:
    """Every case of every option of every command; and the options nothing checks."""
    cases, unchecked = [], []
    top = value_actions(parser)
    if top:
        unchecked += [f"`shunjun {'/'.join(a.option_strings)}` (before the command)" for a in top]
    for path, leaf in leaves(parser):
        actions = value_actions(leaf)
        for action in actions:
            try:
                found = list(tries(action, leaf, paths))
            except LookupError as e:
                unchecked.append(f"`shunjun {' '.join(path)}` {action.option_strings or action.dest}: {e}")
                continue
            for what, value, refused, extra in found:
                argv = list(path)
                positionals = []
                for other in actions:
                    is_it = other is action
                    if not is_it and not (other.required or not other.option_strings):
                        continue
                    v = value if is_it else valid_value(other, paths)
                    n = other.nargs if isinstance(other.nargs, int) else 1
                    vals = [v] + [valid_value(other, paths)] * (n - 1) if is_it else [v] * n
                    if not other.option_strings:
                        positionals += vals
                    elif isinstance(other.nargs, int):
                        argv += [max(other.option_strings, key=len), *vals]
                    else:
                        argv.append(f"{max(other.option_strings, key=len)}={v}")
                argv += extra + (["--", *positionals] if positionals else [])
                cases.append(Case(path, action, what, argv, refused))
    return cases, unchecked


# ------------------------------------------------------------------------ the test

@pytest.fixture
def guarded_parser(monkeypatch):
    """build_parser() with every command's function a tripwire, and no serial port."""
    parser = cli.build_parser()
    for _, leaf in leaves(parser):
        leaf.set_defaults(func=_tripwire)
    monkeypatch.setattr(cli, "build_parser", lambda: parser)

    def no_port(*a, **k):
        raise WorkStarted("a serial port was opened")
    monkeypatch.setattr(serial, "serial_for_url", no_port)
    monkeypatch.setattr(serial.Serial, "open", no_port)
    return parser


def _files(tmp: Path) -> set:
    return {p.relative_to(tmp) for p in tmp.rglob("*")}


def run_case(case: Case, parser, tmp: Path, capsys) -> tuple[str, str | None, float]:
    """(how it ended, what was wrong or None, the CPU time a refusal took [s])."""
    capsys.readouterr()
    if not case.refused:
        try:
            args = parser.parse_args(case.argv)
            O.check_outputs(args)
        except SystemExit:
            return "refused a good value", capsys.readouterr().err.strip(), 0.0
        return "accepted", None, 0.0
    before = _files(tmp)
    t0 = time.process_time()
    try:
        code = cli.main(case.argv)
    except SystemExit as e:
        code = e.code
    except WorkStarted as e:
        return "work started", f"the command ran ({e})", 0.0
    elapsed = time.process_time() - t0
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    options = case.action.option_strings or [case.action.dest, case.action.metavar or ""]
    ended = f"exit {code}"
    if code not in (1, 2):
        return ended, f"exit code {code}", elapsed
    if len(lines) != 1 or "error:" not in lines[0] or not any(o and o in lines[0] for o in options):
        return ended, f"not one error line naming {case.option}: {err!r}", elapsed
    if _files(tmp) != before:
        return ended, f"wrote {sorted(map(str, _files(tmp) - before))}", elapsed
    if elapsed > MAX_REFUSAL_S:
        return ended, f"took {elapsed:.2f} s", elapsed
    return ended, None, elapsed


def test_every_option_refuses_bad_values_before_any_work(guarded_parser, tmp_path, capsys,
                                                         monkeypatch):
    monkeypatch.chdir(tmp_path)
    cases, unchecked = build_cases(guarded_parser, Paths(tmp_path))
    assert unchecked == [], "options without a check in cli/options.py:\n" + "\n".join(unchecked)
    ended = collections.Counter()
    by_kind = collections.Counter()
    failures, slowest = [], 0.0
    for case in cases:
        how, problem, elapsed = run_case(case, guarded_parser, tmp_path, capsys)
        slowest = max(slowest, elapsed)
        ended[how] += 1
        by_kind[type(case.action.type).__name__ if case.action.type else "choices"] += 1
        if problem:
            failures.append(f"{case}: {how}: {problem}")
    commands = {c.command for c in cases}
    options = {(c.command, c.option) for c in cases}
    with capsys.disabled():
        print(f"\n  CLI cases: {len(cases)} over {len(options)} options of {len(commands)} "
              f"commands; ended: {dict(ended)}; slowest refusal {slowest * 1e3:.1f} ms CPU; "
              f"by check: {dict(by_kind)}")
    assert failures == [], f"{len(failures)} of {len(cases)} cases:\n" + "\n".join(failures)
    # Every command that takes a value is in the table (servo ports takes none).
    every = {path for path, leaf in leaves(cli.build_parser()) if value_actions(leaf)}
    assert commands == every
    assert ended["accepted"] > 0 and ended["exit 2"] > 400


def test_an_option_without_a_check_fails_the_table(tmp_path):
    parser = cli.build_parser()
    _, leaf = next(leaves(parser))
    leaf.add_argument("--new-number", type=int, default=3)
    _, unchecked = build_cases(parser, Paths(tmp_path))
    assert len(unchecked) == 1 and "--new-number" in unchecked[0]


def test_the_declared_ranges_are_the_real_ones():
    parser = cli.build_parser()
    types = {(path, a.dest): a.type for path, leaf in leaves(parser) for a in value_actions(leaf)}
    # The calibration's pose counts: the solve's own minimum.
    for key in [(("demo",), "poses"), (("calibrate", "poses"), "n"),
                (("calibrate", "synth"), "n"), (("calibrate", "collect"), "n")]:
        assert types[key].lo == MIN_SAMPLES and types[key].hi is None
    # Servo IDs: what the protocol checks.
    assert types[(("servo", "move"), "id")] is O.SERVO_ID
    for i in (O.SERVO_ID.lo, O.SERVO_ID.hi):
        check_id(i)
    for i in (O.SERVO_ID.lo - 1, O.SERVO_ID.hi + 1):
        with pytest.raises(ValueError):
            check_id(i)
    assert types[(("run",), "baud")].rates == BAUDRATES
    assert types[(("servo", "scan"), "baud")].rates == BAUDRATES
    assert sorted(O.ROBOT.names()) == sorted(NAMED_ROBOTS)
    assert types[(("servo", "emulate"), "fault_rate")] is O.PROBABILITY
