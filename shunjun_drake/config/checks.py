"""Declared bounds of config fields, and ``check``, which applies them to a built object.

A field declares what it accepts in its metadata, ``field(default=0.5,
metadata=spec(0.1, 2.0, "m"))``; ``check(obj, source)`` walks the object
(nested dataclasses, lists, dicts, tagged unions), applies each field's
``Spec`` (every float finite unless declared otherwise), then each
dataclass's ``cross_checks()``, and raises naming the field, the value, what
is valid and the fix, at the file:line:column the value came from when the
reader (config/files.py) passes its marks.
"""

import dataclasses
import functools
import math
import numbers
import re
import types
import typing
from dataclasses import dataclass

import numpy as np

from shunjun_drake.errors import ConfigError


@dataclass(frozen=True)
class Spec:
    """What a field accepts beyond its type; for a list or dict it applies to each item."""
    lo: float | None = None            # lowest value (inclusive unless lo_open)
    hi: float | None = None            # highest value (inclusive unless hi_open)
    unit: str = ""
    lo_open: bool = False
    hi_open: bool = False
    n: int | tuple | None = None        # allowed list lengths
    choices: tuple | None = None        # allowed values
    finite: bool = True                 # False: +-inf allowed
    nan: bool = False                   # True: NaN allowed (a missing measurement)
    nonempty: bool = False              # a string must not be ""
    labels: tuple = ()                  # names of list items, shown with their index
    note: str = ""                      # why, or what to do, added to the message


def spec(lo=None, hi=None, unit: str = "", **kw) -> dict:
    """Field metadata: ``field(default=0.5, metadata=spec(0.1, 2.0, "m"))``."""
    return {"spec": Spec(lo, hi, unit, **kw)}


_DEFAULT = Spec()


# --- messages ------------------------------------------------------------------------
def show(value) -> str:
    text = repr(value.tolist() if isinstance(value, np.ndarray) else value)
    return text if len(text) <= 80 else text[:77] + "..."


def join(path: str, name) -> str:
    if isinstance(name, int):
        return f"{path}[{name}]"
    return f"{path}.{name}" if path else str(name)


def _num(x) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _bounds(s: Spec) -> str:
    if s.lo is not None and s.hi is not None:
        text = f"{'(' if s.lo_open else '['}{_num(s.lo)}, {_num(s.hi)}{')' if s.hi_open else ']'}"
        return f"within {text}"
    if s.lo is not None:
        return f"{'>' if s.lo_open else '>='} {_num(s.lo)}"
    return f"{'<' if s.hi_open else '<='} {_num(s.hi)}"


class Place:
    """Turns a field path into the best place to name: file:line:col of it or its parent."""

    def __init__(self, source: str, marks=()):
        self.source, self.marks = source, list(marks)    # [(name, {path: (line, col)})], last wins

    def __call__(self, path: str) -> str:
        while True:
            for name, table in reversed(self.marks):
                if path in table:
                    line, col = table[path]
                    return f"{name}:{line + 1}:{col + 1}"
            if not path:
                return self.source
            # Drop the last `.key` or `[i]`; a path that ends otherwise (a damaged file's
            # key such as "a[b") goes straight to the document.
            parent = re.sub(r"(\.[^.\[]*|\[\d+\])$", "", path)
            path = parent if parent != path else ""


class Fail:
    """Raises the error for a field: its place, its path, the value, what is valid, the fix."""

    def __init__(self, place: Place, error: type, fix: str):
        self.place, self.error, self.fix = place, error, fix

    def __call__(self, path: str, value, want: str, labels: tuple = ()):
        shown = path
        m = re.search(r"\[(\d+)\]$", path)
        if m and labels and int(m.group(1)) < len(labels):
            shown = f"{path} ({labels[int(m.group(1))]})"
        raise self.error(f"{self.place(path)}: field `{shown}` = {show(value)} is invalid: "
                         f"{want}. {self.fix}")

    def raw(self, path: str, text: str, error: type | None = None):
        raise (error or self.error)(f"{self.place(path)}: {text}")


# --- types ---------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def field_types(cls) -> dict:
    hints = typing.get_type_hints(cls)
    return {f.name: (hints[f.name], f) for f in dataclasses.fields(cls)}


def union_args(typ) -> tuple | None:
    if typing.get_origin(typ) in (typing.Union, types.UnionType):
        return typing.get_args(typ)
    return None


def type_name(typ) -> str:
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}.get(
        typ, getattr(typ, "__name__", str(typ)))


def _is_real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


# --- checking a built object -----------------------------------------------------------
def check(obj, source: str, *, error: type = ConfigError, fix: str = "Fix that value.",
          marks=()) -> object:
    """Check a config dataclass and everything inside it; return it.

    Raises ``error`` (ConfigError by default) naming the first bad field.
    ``marks`` (from ``parse_yaml``) lets the message give the file, line and column.
    """
    fail = Fail(Place(source, marks), error, fix)
    _check_object(obj, "", fail)
    return obj


def _check_object(obj, path: str, fail: Fail) -> None:
    for name, (typ, f) in field_types(type(obj)).items():
        _check_value(getattr(obj, name), typ, f.metadata.get("spec", _DEFAULT), join(path, name),
                     fail)
    for sub, problem in getattr(obj, "cross_checks", lambda: ())():
        where = join(path, sub) if sub else path
        if isinstance(problem, Exception):
            fail.raw(where, f"field `{where}`: {problem}", type(problem))
        fail(where, _resolve(obj, sub), problem)


def _check_value(v, typ, s: Spec, path: str, fail: Fail, labels: tuple = ()) -> None:
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if typ is float:
        if not _is_real(v):
            fail(path, v, f"expected a number{' in ' + s.unit if s.unit else ''}", labels)
        try:
            x = float(v)
        except OverflowError:
            fail(path, v, "expected a number within a float's range", labels)
        _check_number(x, v, s, path, fail, labels)
    elif typ is int:
        if not _is_int(v):
            fail(path, v, "expected an integer", labels)
        _check_number(int(v), v, s, path, fail, labels)
    elif typ is str:
        if not isinstance(v, str):
            fail(path, v, "expected a string", labels)
        if s.nonempty and not v:
            fail(path, v, f"expected a non-empty string{'; ' + s.note if s.note else ''}", labels)
        _check_choice(v, s, path, fail, labels)
    elif typ is bool:
        if not isinstance(v, (bool, np.bool_)):
            fail(path, v, "expected true or false", labels)
    elif origin is list:
        if not (isinstance(v, (list, tuple)) or isinstance(v, np.ndarray) and v.ndim == 1):
            fail(path, v, "expected a list")
        if s.n is not None:
            allowed = s.n if isinstance(s.n, tuple) else (s.n,)
            if len(v) not in allowed:
                count = " or ".join(str(n) for n in allowed)
                names = f" {list(s.labels)}" if s.labels else ""
                fail(path, v, f"expected a list of {count} values{names}"
                     f"{'; ' + s.note if s.note else ''}")
        for i, item in enumerate(v):
            _check_value(item, args[0], s, join(path, i), fail, s.labels)
    elif origin is dict:
        if not isinstance(v, dict):
            fail(path, v, "expected a mapping")
        for k, item in v.items():
            if not isinstance(k, str):
                fail(path, v, f"expected text keys, got {k!r}")
            _check_value(item, args[1], s, join(path, k), fail)
    elif union_args(typ) is not None:
        options = [a for a in union_args(typ) if a is not type(None)]
        if v is None and type(None) in args:
            return
        match = next((a for a in options if isinstance(v, typing.get_origin(a) or a)), None)
        if match is None:
            fail(path, v, f"expected one of {[type_name(a) for a in options]}")
        _check_value(v, match, s, path, fail, labels)
    elif dataclasses.is_dataclass(typ):
        if not isinstance(v, typ):
            fail(path, v, f"expected a {typ.__name__}")
        _check_object(v, path, fail)
    else:
        raise TypeError(f"config.check cannot check the type {typ} of `{path}`")


def _check_number(x, v, s: Spec, path, fail, labels) -> None:
    if math.isnan(x):
        if not s.nan:
            fail(path, v, "expected a number, not NaN", labels)
        return
    if math.isinf(x) and s.finite:
        fail(path, v, "expected a finite number", labels)
    _check_choice(v, s, path, fail, labels)
    low_bad = s.lo is not None and (x <= s.lo if s.lo_open else x < s.lo)
    high_bad = s.hi is not None and (x >= s.hi if s.hi_open else x > s.hi)
    if low_bad or high_bad:
        unit = f" {s.unit}" if s.unit else ""
        kind = "an integer" if isinstance(x, int) else "a finite number" if s.finite else "a number"
        fail(path, v, f"expected {kind} {_bounds(s)}{unit}"
             f"{'; ' + s.note if s.note else ''}", labels)


def _check_choice(v, s: Spec, path, fail, labels) -> None:
    if s.choices is not None and v not in s.choices:
        fail(path, v, f"expected one of {list(s.choices)}{'; ' + s.note if s.note else ''}",
             labels)


def _resolve(obj, path: str):
    for part in re.findall(r"[^.\[\]]+|\[\d+\]", path):
        if part.startswith("["):
            obj = obj[int(part[1:-1])]
        elif isinstance(obj, dict):
            obj = obj.get(part)
        else:
            obj = getattr(obj, part, None)
    return obj
