"""Reading and checking configuration dataclasses: the one mechanism behind every loader.

Every dataclass the package reads from a file (scenario, robot, calibration,
samples, detector config, a replay folder's meta.json, waypoints) goes through
here, so a bad file gets the same kind of answer wherever it is read:

* ``load_yaml(schema, *docs)`` first checks each YAML document against the
  schema itself (a syntax error, a byte that is not UTF-8, a wrong type, an
  unknown key, a bad ``!Tag``, or with ``complete=True`` a missing key), then
  reads it with pydrake's ``yaml_load_typed``. ``from_plain(schema, value)``
  does the same for JSON-decoded data. Errors name ``file:line:column`` and the
  field's path (``servos.neutral_angle_rad[2]``).
* ``check(obj, source)`` then applies what the fields declare: every float
  finite unless declared otherwise, and the ranges, lengths and choices given
  by ``spec(...)`` in a field's metadata, through nested dataclasses, lists,
  dicts and tagged unions; then each dataclass's ``cross_checks()`` (rules
  between fields, as ``(path, problem)`` pairs). Loaders call it after loading;
  code that builds a config in Python calls it (via ``validate``) before use.

Every failure is a ``ConfigError`` (or the caller's ``error`` type) whose
message names the place, the field, the value, what is valid and the fix.
"""

import dataclasses
import functools
import json
import math
import numbers
import re
import types
import typing
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.yaml import yaml_load_typed

from shunjun_drake.errors import ConfigError, ModelFileError

#: Nodes a document may have before it is refused (alias bombs, absurd files).
MAX_NODES = 200_000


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
def _show(value) -> str:
    text = repr(value.tolist() if isinstance(value, np.ndarray) else value)
    return text if len(text) <= 80 else text[:77] + "..."


def _join(path: str, name) -> str:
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


class _Place:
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
            path = re.sub(r"(\.[^.\[]*|\[\d+\])$", "", path) if re.search(r"[.\[]", path) else ""


class _Fail:
    def __init__(self, place: _Place, error: type, fix: str):
        self.place, self.error, self.fix = place, error, fix

    def __call__(self, path: str, value, want: str, labels: tuple = ()):
        shown = path
        m = re.search(r"\[(\d+)\]$", path)
        if m and labels and int(m.group(1)) < len(labels):
            shown = f"{path} ({labels[int(m.group(1))]})"
        raise self.error(f"{self.place(path)}: field `{shown}` = {_show(value)} is invalid: "
                         f"{want}. {self.fix}")

    def raw(self, path: str, text: str, error: type | None = None):
        raise (error or self.error)(f"{self.place(path)}: {text}")


# --- types ---------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _hints(cls) -> dict:
    hints = typing.get_type_hints(cls)
    return {f.name: (hints[f.name], f) for f in dataclasses.fields(cls)}


def _union_args(typ) -> tuple | None:
    if typing.get_origin(typ) in (typing.Union, types.UnionType):
        return typing.get_args(typ)
    return None


def _type_name(typ) -> str:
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
    fail = _Fail(_Place(source, marks), error, fix)
    _check_object(obj, "", fail)
    return obj


def _check_object(obj, path: str, fail: _Fail) -> None:
    for name, (typ, f) in _hints(type(obj)).items():
        _check_value(getattr(obj, name), typ, f.metadata.get("spec", _DEFAULT), _join(path, name),
                     fail)
    for sub, problem in getattr(obj, "cross_checks", lambda: ())():
        where = _join(path, sub) if sub else path
        if isinstance(problem, Exception):
            fail.raw(where, f"field `{where}`: {problem}", type(problem))
        fail(where, _resolve(obj, sub), problem)


def _check_value(v, typ, s: Spec, path: str, fail: _Fail, labels: tuple = ()) -> None:
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if typ is float:
        if not _is_real(v):
            fail(path, v, f"expected a number{' in ' + s.unit if s.unit else ''}", labels)
        try:
            x = float(v)
        except OverflowError:
            fail(path, v, "expected a number of a float's size", labels)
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
            _check_value(item, args[0], s, _join(path, i), fail, s.labels)
    elif origin is dict:
        if not isinstance(v, dict):
            fail(path, v, "expected a mapping")
        for k, item in v.items():
            if not isinstance(k, str):
                fail(path, v, f"expected text keys, got {k!r}")
            _check_value(item, args[1], s, _join(path, k), fail)
    elif _union_args(typ) is not None:
        options = [a for a in _union_args(typ) if a is not type(None)]
        if v is None and type(None) in args:
            return
        match = next((a for a in options if isinstance(v, typing.get_origin(a) or a)), None)
        if match is None:
            fail(path, v, f"expected one of {[_type_name(a) for a in options]}")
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


# --- YAML ------------------------------------------------------------------------------
@dataclass(frozen=True)
class YamlText:
    """YAML text and the name its errors carry: a file name, ``<yaml>`` or ``--overrides``."""
    text: str
    name: str = "<yaml>"


def read_text(path, what: str = "config") -> str:
    """A UTF-8 text file; ModelFileError if it cannot be read, ConfigError at a non-UTF-8 byte."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ModelFileError(f"{what} file {path} does not exist") from None
    except OSError as e:
        raise ModelFileError(f"{what} file {path} cannot be read ({e.strerror or e})") from e
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        start = data.rfind(b"\n", 0, e.start) + 1
        line = data.count(b"\n", 0, e.start) + 1
        col = len(data[start:e.start].decode("utf-8", "replace")) + 1
        raise ConfigError(f"{path}:{line}:{col}: byte 0x{data[e.start]:02x} is not UTF-8 "
                          f"({e.reason}); a {what} file is UTF-8 text: fix or remove it") from None


def yaml_file(path, what: str = "config") -> YamlText:
    return YamlText(read_text(path, what), str(path))


class _Loader(yaml.SafeLoader):
    """pydrake's reading of YAML (a ``!Tag`` mapping gets a ``_tag`` key), keeping the nodes."""


_Loader.add_multi_constructor(
    "", lambda loader, tag, node: {**loader.construct_mapping(node), "_tag": tag})


def _line_col(text: str, index: int) -> tuple[int, int]:
    return text.count("\n", 0, index), index - (text.rfind("\n", 0, index) + 1)


def parse_yaml(doc: YamlText, *, error: type = ConfigError):
    """(plain data, {path: (line, col)}) of one YAML document; a syntax error names line:col."""
    loader = None
    try:
        loader = _Loader(doc.text)      # it checks the characters at once
        node = loader.get_single_node()
        plain = loader.construct_document(node) if node is not None else None
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"{doc.name}:{mark.line + 1}:{mark.column + 1}" if mark else doc.name
        problem = " ".join(p for p in (e.context, e.problem) if p)
        raise error(f"{where}: YAML syntax error: {problem}. Fix the YAML there") from None
    except yaml.reader.ReaderError as e:
        line, col = _line_col(doc.text, e.position)
        raise error(f"{doc.name}:{line + 1}:{col + 1}: character {e.character!r} is not "
                    f"allowed in YAML; remove it") from None
    except (RecursionError, MemoryError):
        raise error(f"{doc.name}: the YAML is nested too deeply") from None
    finally:
        if loader is not None:
            loader.dispose()
    marks: dict[str, tuple[int, int]] = {}
    budget = [MAX_NODES]

    def walk(n, path, inside):
        budget[0] -= 1
        if budget[0] < 0:
            raise error(f"{doc.name}: the YAML has more than {MAX_NODES} nodes (aliases that "
                        f"repeat themselves?); refused")
        if id(n) in inside:
            line, col = marks.get(path, (0, 0))
            raise error(f"{doc.name}:{line + 1}:{col + 1}: an alias refers to the node that "
                        f"holds it; refused")
        inside = inside | {id(n)}
        if isinstance(n, yaml.MappingNode):
            for k, v in n.value:
                if isinstance(k, yaml.ScalarNode):
                    child = _join(path, k.value)
                    marks[child] = (v.start_mark.line, v.start_mark.column)
                    walk(v, child, inside)
        elif isinstance(n, yaml.SequenceNode):
            for i, v in enumerate(n.value):
                marks[_join(path, i)] = (v.start_mark.line, v.start_mark.column)
                walk(v, _join(path, i), inside)

    if node is not None:
        try:
            walk(node, "", frozenset())
        except RecursionError:
            raise error(f"{doc.name}: the YAML is nested too deeply") from None
    return plain, marks


def load_yaml(schema, *docs: YamlText, defaults=None, complete: bool = False,
              error: type = ConfigError, fix: str = "Fix that value in the YAML.",
              source: str | None = None):
    """A checked ``schema`` instance from YAML documents read in order on top of ``defaults``.

    Each document is checked against the schema (types, keys, tags; with
    ``complete`` every field must be present) and read with pydrake's
    ``yaml_load_typed``; the result is then checked with ``check``.
    """
    obj = defaults if defaults is not None else schema()
    all_marks = []
    for doc in docs:
        plain, marks = parse_yaml(doc, error=error)
        all_marks.append((doc.name, marks))
        fail = _Fail(_Place(doc.name, [(doc.name, marks)]), error, fix)
        if plain is None:
            fail.raw("", f"no YAML mapping (the text is empty); expected the fields of "
                         f"{schema.__name__}")
        if isinstance(plain, dict):
            plain = {k: v for k, v in plain.items() if not str(k).startswith("_")}
        _check_plain_document(plain, schema, fail, complete)
        try:
            obj = yaml_load_typed(schema=schema, data=doc.text, defaults=obj,
                                  allow_schema_with_no_yaml=not complete)
        except Exception as e:  # noqa: BLE001 - _check_plain should have caught it; say so
            raise error(f"{doc.name}: cannot read it as a {schema.__name__}: {e}") from e
    return check(obj, source or (docs[-1].name if docs else schema.__name__), error=error,
                 fix=fix, marks=all_marks)


# --- JSON ------------------------------------------------------------------------------
def parse_json(text: str, name: str, *, error: type = ConfigError, line: int = 1):
    """JSON text as plain data; a syntax error names name:line:col (``line`` of its first line)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{name}:{e.lineno + line - 1}:{e.colno}: not JSON: {e.msg}") from None
    except RecursionError:
        raise error(f"{name}: the JSON is nested too deeply") from None


def from_plain(schema, value, source: str, *, complete: bool = False,
               error: type = ConfigError, fix: str = "Fix that value."):
    """A checked ``schema`` instance from JSON-like data, by the same rules as ``load_yaml``."""
    fail = _Fail(_Place(source), error, fix)
    _check_plain_document(value, schema, fail, complete)
    return check(_build(schema, value), source, error=error, fix=fix)


# --- checking plain data against a schema (pydrake's rules, with the path) --------------
def _plain_scalar(v, typ):
    """v converted as yaml_load_typed converts a scalar, or None if it would refuse it."""
    if type(v) is typ:
        return v
    if type(v) is int and typ is float:
        try:
            return float(v)
        except OverflowError:
            return None
    if type(v) is float and typ is int and v.is_integer():
        return int(v)
    if type(v) is str and typ in (float, int):
        try:
            return typ(v)
        except ValueError:
            return None
    if type(v) is str and typ is bool and v in ("true", "false"):
        return v == "true"
    return None


def _describe(v) -> str:
    kind = {dict: "a mapping", list: "a list", type(None): "null"}.get(type(v))
    return kind or f"{type(v).__name__} {_show(v)}"


def _check_plain_document(value, schema, fail: _Fail, complete: bool) -> None:
    try:
        _check_plain(value, schema, "", fail, complete, [MAX_NODES])
    except RecursionError:
        fail.raw("", "the document is nested too deeply")


def _check_plain(v, typ, path: str, fail: _Fail, complete: bool, budget: list) -> None:
    budget[0] -= 1
    if budget[0] < 0:
        fail.raw(path, f"more than {MAX_NODES} values; refused")
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if typ in (bool, int, float, str):
        if _plain_scalar(v, typ) is None:
            size = " within a float's range" if type(v) is int and typ is float else ""
            fail.raw(path, f"field `{path}`: expected {_type_name(typ)}{size}, got "
                     f"{_describe(v)}. {fail.fix}")
    elif origin is list:
        if not isinstance(v, list):
            fail.raw(path, f"field `{path}`: expected a list, got {_describe(v)}. {fail.fix}")
        for i, item in enumerate(v):
            _check_plain(item, args[0], _join(path, i), fail, complete, budget)
    elif origin is dict:
        if not isinstance(v, dict) or "_tag" in v:
            fail.raw(path, f"field `{path}`: expected a mapping, got "
                     f"{'a !tag' if isinstance(v, dict) else _describe(v)}. {fail.fix}")
        for k, item in v.items():
            if not isinstance(k, str):
                fail.raw(path, f"field `{path}`: key {k!r} is not text. {fail.fix}")
            _check_plain(item, args[1], _join(path, k), fail, complete, budget)
    elif _union_args(typ) is not None:
        options = _union_args(typ)
        tags = [f"!{a.__name__}" for a in options]
        if not isinstance(v, dict):
            fail.raw(path, f"field `{path}`: expected a tagged mapping, one of "
                     f"{', '.join(t + ' {...}' for t in tags)}; got {_describe(v)}")
        tag = v.get("_tag")
        if tag is not None and tag not in tags:
            fail.raw(path, f"field `{path}`: the tag {tag} is not one of {tags}")
        chosen = options[tags.index(tag)] if tag is not None else options[0]
        _check_plain({k: x for k, x in v.items() if k != "_tag"}, chosen, path, fail, complete,
                     budget)
    elif dataclasses.is_dataclass(typ):
        if not isinstance(v, dict):
            fail.raw(path, f"{'field `' + path + '`' if path else 'the document'}: expected a "
                     f"mapping of {typ.__name__}'s fields, got {_describe(v)}. {fail.fix}")
        fields = _hints(typ)
        if "_tag" in v:
            fail.raw(path, f"{'field `' + path + '`' if path else 'the document'} takes no "
                     f"type tag ({v['_tag']}); remove it")
        for k in v:
            if k not in fields:
                fail.raw(_join(path, k), f"field `{_join(path, k)}` is not a field of "
                         f"{typ.__name__} (unknown key {k!r}); its fields are "
                         f"{list(fields)}")
        missing = [k for k, (_, f) in fields.items() if k not in v and (
            complete or (f.default is dataclasses.MISSING
                         and f.default_factory is dataclasses.MISSING))]
        if missing:
            fail.raw(path, f"{'field `' + path + '`' if path else 'the document'} lacks the "
                     f"fields {missing}{' (a complete file has all)' if complete else ''}; "
                     f"{typ.__name__} needs them. {fail.fix}")
        for k, item in v.items():
            _check_plain(item, fields[k][0], _join(path, k), fail, complete, budget)
    else:
        raise TypeError(f"config cannot read the type {typ} of `{path}`")


def _build(typ, v):
    """The schema instance from plain data that _check_plain accepted."""
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if typ in (bool, int, float, str):
        return _plain_scalar(v, typ)
    if origin is list:
        return [_build(args[0], x) for x in v]
    if origin is dict:
        return {k: _build(args[1], x) for k, x in v.items()}
    if _union_args(typ) is not None:
        options = _union_args(typ)
        tag = v.get("_tag")
        chosen = next((a for a in options if f"!{a.__name__}" == tag), options[0])
        return _build(chosen, {k: x for k, x in v.items() if k != "_tag"})
    fields = _hints(typ)
    return typ(**{k: _build(fields[k][0], x) for k, x in v.items()})
