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

Modules: ``checks`` (``Spec``, ``spec``, ``check``), ``schema`` (plain data
against a schema, by yaml_load_typed's rules), ``files`` (the readers).
"""

from shunjun_drake.config.checks import Spec, check, spec
from shunjun_drake.config.files import (
    YamlText,
    from_plain,
    load_yaml,
    parse_json,
    parse_yaml,
    read_text,
    yaml_file,
)
