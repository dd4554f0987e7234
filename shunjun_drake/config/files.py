"""Reading config files: UTF-8 text, YAML with every value's line and column, JSON.

``load_yaml(schema, *docs)`` checks each YAML document against the schema
(config/schema.py), reads it with pydrake's ``yaml_load_typed`` on top of the
previous ones, and checks the result (config/checks.py) with the documents'
marks, so that every error names file:line:column. ``from_plain`` does the
same for JSON-decoded data.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed

from shunjun_drake.config.checks import Fail, Place, check, join
from shunjun_drake.config.schema import MAX_NODES, build, check_plain_document
from shunjun_drake.errors import ConfigError, ModelFileError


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
    except RecursionError:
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
                    child = join(path, k.value)
                    marks[child] = (v.start_mark.line, v.start_mark.column)
                    walk(v, child, inside)
        elif isinstance(n, yaml.SequenceNode):
            for i, v in enumerate(n.value):
                marks[join(path, i)] = (v.start_mark.line, v.start_mark.column)
                walk(v, join(path, i), inside)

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
        fail = Fail(Place(doc.name, [(doc.name, marks)]), error, fix)
        if plain is None:
            fail.raw("", f"no YAML mapping (the text is empty); expected the fields of "
                         f"{schema.__name__}")
        if isinstance(plain, dict):
            plain = {k: v for k, v in plain.items() if not str(k).startswith("_")}
        check_plain_document(plain, schema, fail, complete)
        try:
            obj = yaml_load_typed(schema=schema, data=doc.text, defaults=obj,
                                  allow_schema_with_no_yaml=not complete)
        except Exception as e:  # check_plain_document refuses what it knows; name the rest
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
    fail = Fail(Place(source), error, fix)
    check_plain_document(value, schema, fail, complete)
    return check(build(schema, value), source, error=error, fix=fix)
