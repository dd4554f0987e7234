"""Plain data (decoded YAML or JSON) checked against a dataclass schema, by yaml_load_typed's rules.

``check_plain_document`` refuses, with the field's path, what pydrake's loader
would refuse or trip on (a wrong type, an unknown key, a bad tag, a missing
key), so that its errors never surface as tracebacks; ``build`` makes the
schema instance from checked JSON data (YAML goes through yaml_load_typed).
"""

import dataclasses
import typing

from shunjun_drake.config.checks import Fail, field_types, join, show, type_name, union_args

#: Values a document may hold before it is refused (alias bombs, absurd files).
MAX_NODES = 200_000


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
    return kind or f"{type(v).__name__} {show(v)}"


def _optional(typ):
    """X for the type `X | None` (Optional[X]), else None."""
    args = union_args(typ)
    if args is None or type(None) not in args or len(args) != 2:
        return None
    return next(a for a in args if a is not type(None))


def check_plain_document(value, schema, fail: Fail, complete: bool) -> None:
    try:
        _check_plain(value, schema, "", fail, complete, [MAX_NODES])
    except RecursionError:
        fail.raw("", "the document is nested too deeply")


def _check_plain(v, typ, path: str, fail: Fail, complete: bool, budget: list) -> None:
    budget[0] -= 1
    if budget[0] < 0:
        fail.raw(path, f"more than {MAX_NODES} values; refused")
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if typ in (bool, int, float, str):
        if _plain_scalar(v, typ) is None:
            size = " within a float's range" if type(v) is int and typ is float else ""
            fail.raw(path, f"field `{path}`: expected {type_name(typ)}{size}, got "
                     f"{_describe(v)}. {fail.fix}")
    elif origin is list:
        if not isinstance(v, list):
            fail.raw(path, f"field `{path}`: expected a list, got {_describe(v)}. {fail.fix}")
        for i, item in enumerate(v):
            _check_plain(item, args[0], join(path, i), fail, complete, budget)
    elif origin is dict:
        if not isinstance(v, dict) or "_tag" in v:
            fail.raw(path, f"field `{path}`: expected a mapping, got "
                     f"{'a !tag' if isinstance(v, dict) else _describe(v)}. {fail.fix}")
        for k, item in v.items():
            if not isinstance(k, str):
                fail.raw(path, f"field `{path}`: key {k!r} is not text. {fail.fix}")
            _check_plain(item, args[1], join(path, k), fail, complete, budget)
    elif _optional(typ) is not None:       # `X | None`: null, or an X (no tag)
        if v is not None:
            _check_plain(v, _optional(typ), path, fail, complete, budget)
    elif union_args(typ) is not None:
        options = union_args(typ)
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
        fields = field_types(typ)
        if "_tag" in v:
            fail.raw(path, f"{'field `' + path + '`' if path else 'the document'} takes no "
                     f"type tag ({v['_tag']}); remove it")
        for k in v:
            if k not in fields:
                fail.raw(join(path, k), f"field `{join(path, k)}` is not a field of "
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
            _check_plain(item, fields[k][0], join(path, k), fail, complete, budget)
    else:
        raise TypeError(f"config cannot read the type {typ} of `{path}`")


def build(typ, v):
    """The schema instance from plain data that _check_plain accepted."""
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if typ in (bool, int, float, str):
        return _plain_scalar(v, typ)
    if origin is list:
        return [build(args[0], x) for x in v]
    if origin is dict:
        return {k: build(args[1], x) for k, x in v.items()}
    if _optional(typ) is not None:
        return None if v is None else build(_optional(typ), v)
    if union_args(typ) is not None:
        options = union_args(typ)
        tag = v.get("_tag")
        chosen = next((a for a in options if f"!{a.__name__}" == tag), options[0])
        return build(chosen, {k: x for k, x in v.items() if k != "_tag"})
    fields = field_types(typ)
    return typ(**{k: build(fields[k][0], x) for k, x in v.items()})
