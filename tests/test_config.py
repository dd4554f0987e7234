"""shunjun_drake.config, the one loader and checker behind every file format: places, types, bounds.

The loaders' own tests check their messages; these check the mechanism: a
syntax error or a byte that is not UTF-8 names file:line:column, a bad value
names its field and where it was written, and every number of every loaded
dataclass declares its bounds (so the next field added is checked too).
"""

import dataclasses
import hashlib
import typing

import pytest

from shunjun_drake.calibration import CalibrationSample, SamplesHeader, load_calibration, read_samples
from shunjun_drake.calibration.io import Calibration
from shunjun_drake.camera.recording import RecordingMeta
from shunjun_drake.config import YamlText, from_plain, load_yaml
from shunjun_drake.config.checks import Place
from shunjun_drake.errors import CalibrationError, ConfigError
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.match.commands import RefereeScript
from shunjun_drake.perception import DetectorConfig, load_detector_config
from shunjun_drake.planning.waypoints import WaypointSet, load_waypoints
from shunjun_drake.robot import RobotParams, load_robot_params
from shunjun_drake.scene.opponent import OpponentPlacement
from shunjun_drake.servo_model import ServoDynamics
from shunjun_drake.station.scenario import Scenario, load_scenario, validate_scenario


# --- the defects of issue 11 -------------------------------------------------------------
@pytest.mark.parametrize("text, where, field", [
    # Reached SceneGraph as "non-finite value".
    ("opponent:\n  lateral_m: .nan\n", "<yaml>:2:14", r"`opponent\.lateral_m` = nan"),
    # Accepted at load, refused only at strike time.
    ("opponent:\n  lateral_m: 40\n", "<yaml>:2:14", r"`opponent\.lateral_m` = 40.0 .*\[-0.5, 0.5\] m"),
    # "cannot convert float NaN to integer".
    ("servos: !IcsServos\n  neutral_angle_rad: [0, .nan, 0, 0, 0]\n", "<yaml>:2:26",
     r"`servos\.neutral_angle_rad\[1\] \(upper_arm_twist\)` = nan"),
    ("opponent: {yaw_deg: -91}", "<yaml>:1:21", r"`opponent\.yaw_deg` .*\[-90, 90\] deg"),
    ("camera: !SimCamera {rate_hz: .inf}", "<yaml>:1:30", r"`camera\.rate_hz` = inf .*finite"),
])
def test_values_never_checked_before_are_refused_where_written(text, where, field):
    with pytest.raises(ConfigError, match=field) as e:
        load_scenario(data=text)
    assert str(e.value).startswith(where + ": ")


@pytest.mark.parametrize("loader, text, where", [
    (load_scenario, "random_seed: 0\nopponent: {lateral_m: 0.1\n", ":3:1: YAML syntax error"),
    (load_robot_params, "name: x\n\tupper_arm_m: 0.1\n", ":2:1: YAML syntax error"),
    (load_detector_config, "kinds: [men\nmin_cluster_size: 3\n", ":2:17: YAML syntax error"),
    (load_waypoints, "home: chudan\npostures: {a: [1, 2}\n", ":2:20: YAML syntax error"),
    (load_scenario, "robot: nom\x07inal\n", ":1:11: character"),
])
def test_yaml_syntax_errors_name_file_line_and_column(tmp_path, loader, text, where):
    path = tmp_path / "f.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        loader(path)
    assert str(e.value).startswith(f"{path}{where}"), e.value


def test_a_byte_that_is_not_utf8_is_named_with_its_line_and_column(tmp_path):
    samples = tmp_path / "s.jsonl"
    samples.write_bytes(b'{"robot": "nominal"}\n{"q_commanded": [0.\xff1]}\n')
    with pytest.raises(ConfigError, match=rf"^{samples}:2:20: byte 0xff is not UTF-8"):
        read_samples(samples)
    scenario = tmp_path / "s.yaml"
    scenario.write_bytes(b"# \xc3\xa9\nrobot: nominal\xe9\n")
    with pytest.raises(ConfigError, match=rf"^{scenario}:2:15: byte 0xe9 is not UTF-8"):
        load_scenario(scenario)


def test_a_signed_calibration_with_a_syntax_error_names_its_line(tmp_path):
    body = "schema_version: 2\nrobot_name: [nominal\n"
    path = tmp_path / "c.yaml"
    path.write_text(body + f"content_sha256: {hashlib.sha256(body.encode()).hexdigest()}\n")
    with pytest.raises(ConfigError, match=rf"^{path}:4:1: YAML syntax error"):
        load_calibration(path)


# --- the mechanism -----------------------------------------------------------------------
def test_an_override_is_named_where_it_was_written():
    with pytest.raises(ConfigError, match=r"^<overrides>:1:24: field `opponent\.distance_m`"):
        load_scenario("sim", overrides="opponent: {distance_m: 9}")
    # A rule between fields points at the nearest place written: here the servos block.
    with pytest.raises(ConfigError, match=r"^<yaml>:1:9: field `servos\.neutral_ics\[0\]`"):
        load_scenario(data="servos: !IcsServos {lower_limit_ics: [9000, 3500, 3500, 3500, 3500]}")


@pytest.mark.parametrize("text, message", [
    ("servos: 0.004", r"`servos`: expected a tagged mapping, one of !SimServos \{\.\.\.\}"),
    ("servos: !Servos {}", r"the tag !Servos is not one of \['!SimServos', '!IcsServos'\]"),
    ("opponent: !OpponentPlacement {}", r"`opponent` takes no type tag"),
    ("opponent: [0.5]", r"`opponent`: expected a mapping of OpponentPlacement's fields, got a list"),
    ("random_seed: true", r"`random_seed`: expected an integer, got bool True"),
    ("initial_position_rad: 0.5", r"`initial_position_rad`: expected a list, got float 0.5"),
    ("initial_position_rad: [0, 0, x, 0, 0]", r"`initial_position_rad\[2\]`: expected a number"),
    ("opponent: {distance_m: 1" + "0" * 400 + "}", r"expected a number within a float's range"),
    ("a: &a [*a]", r"an alias refers to the node that holds it"),
    ("[1, 2]", r"the document: expected a mapping of Scenario's fields"),
    ("", r"no YAML mapping"),
])
def test_what_pydrake_would_trip_on_is_refused_by_field(text, message):
    with pytest.raises(ConfigError, match=message):
        load_scenario(data=text)


def test_an_alias_bomb_is_refused():
    text = "a0: &a0 [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]\n" for i in range(1, 8))
    with pytest.raises(ConfigError, match="more than 200000 nodes"):
        load_scenario(data=text)


def test_complete_means_every_field():
    with pytest.raises(ConfigError, match=r"^<yaml>: the document lacks the fields "
                                          r"\['height_m', 'yaw_deg', 'member'\] \(a complete file has all\)"):
        load_yaml(OpponentPlacement, YamlText("distance_m: 0.5\nlateral_m: 0"), complete=True)


def test_configs_built_in_code_are_checked_the_same_way():
    with pytest.raises(ConfigError, match=r"`upper_arm_m` = 'abc' is invalid: expected a number"):
        RobotParams(upper_arm_m="abc").validate()
    with pytest.raises(ConfigError, match=r"`ids` = \[0, 0, 1, 2, 3\] .*5 different servo IDs"):
        IcsServos(ids=[0, 0, 1, 2, 3]).validate()
    with pytest.raises(ConfigError, match=r"`servos\.damping_gain\[4\] \(wrist_pitch\)`"):
        validate_scenario(Scenario(servos=dataclasses.replace(
            Scenario().servos, damping_gain=[1, 1, 1, 1, float("nan")])))
    with pytest.raises(CalibrationError, match=r"`marker_C` = \[0.1\] .*a list of 3 values"):
        CalibrationSample([0.0] * 5, [0.0] * 5, [0.1]).validate()


def test_json_data_follows_the_yaml_rules():
    # pydrake's conversions: an integral float is an int, a number-like string a number.
    meta = from_plain(SamplesHeader, {"robot": "r", "version": 1.0}, "h")
    assert meta.version == 1 and isinstance(meta.version, int)
    with pytest.raises(ConfigError, match=r"^h: field `version`: expected an integer, got float"):
        from_plain(SamplesHeader, {"robot": "r", "version": 1.5}, "h")
    with pytest.raises(ConfigError, match=r"lacks the fields \['robot'\]"):
        from_plain(SamplesHeader, {}, "h")


# --- every number declares its bounds ------------------------------------------------------
#: The schemas read from files, and the numbers whose rule is a cross check of their own.
LOADED = (Scenario, RobotParams, Calibration, CalibrationSample, SamplesHeader, DetectorConfig,
          RecordingMeta, WaypointSet, ServoDynamics, RefereeScript)
CROSS_CHECKED = {("Calibration", "schema_version"), ("Calibration", "num_joints"),
                 # bounded by `std` (its diagonal) and positive semi-definiteness
                 ("Calibration", "covariance"),
                 ("SamplesHeader", "version"), ("SamplesHeader", "num_joints")}


def _dataclasses(schema, seen=None):
    seen = set() if seen is None else seen
    if schema in seen:
        return seen
    seen.add(schema)
    for f in dataclasses.fields(schema):
        for t in _types(typing.get_type_hints(schema)[f.name]):
            if dataclasses.is_dataclass(t):
                _dataclasses(t, seen)
    return seen


def _types(t):
    yield t
    for a in typing.get_args(t):
        yield from _types(a)


def test_every_number_of_every_loaded_dataclass_declares_its_bounds():
    schemas = set().union(*(_dataclasses(s) for s in LOADED))
    assert IcsServos in schemas and len(schemas) >= 15
    missing = []
    for schema in schemas:
        hints = typing.get_type_hints(schema)
        for f in dataclasses.fields(schema):
            numeric = {int, float} & set(_types(hints[f.name]))
            s = f.metadata.get("spec")
            bounded = s is not None and (s.lo is not None or s.hi is not None or s.choices)
            if numeric and not bounded and (schema.__name__, f.name) not in CROSS_CHECKED:
                missing.append(f"{schema.__name__}.{f.name}")
    assert not missing, f"numbers without declared bounds (add metadata=spec(...)): {missing}"


def test_a_damaged_key_is_placed_at_its_document_not_looped_on():
    """A key the path grammar does not end with (a bit-flipped "q[x") is placed at the
    file; the slow loader fuzz hung on one before."""
    place = Place("s.jsonl", [("s.jsonl", {"header": (0, 0), "header.robot": (1, 4)})])
    assert place("header.robot[x") == "s.jsonl"
    assert place("header.robot.name[2]") == "s.jsonl:2:5"
    assert place("other") == "s.jsonl"
