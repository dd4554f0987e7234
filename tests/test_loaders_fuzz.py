"""Every loader under random corruption: a typed error that names the place, or a correct load.

Each loader (scenario, robot, calibration, samples, detector config, a replay
folder's meta.json and frame, waypoints, IcsServos inside a scenario) is given
a valid file that hypothesis damages: cut short, bits flipped, or one value
replaced by a wrong type, NaN or infinity, a huge number, or one key dropped.
The only acceptable outcomes are a ShunjunError whose message names a field
(in backticks), a file:line:column or the file, or a load whose result the
package can use (each case's ``use``). A calibration changed field by field is
signed again first (else every change is its checksum's refusal).

The tally (cases per outcome) is printed at the end of the module; ``-m slow``
runs a sweep ten times larger, not derandomized.
"""

import collections
import copy
import dataclasses
import hashlib
import io
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.common.yaml import yaml_dump, yaml_dump_typed, yaml_load_data

from shunjun_drake.calibration import (
    PARAMETER_NAMES,
    Calibration,
    CalibrationSample,
    SamplesHeader,
    apply_calibration,
    load_calibration,
    read_samples,
    samples_to_arrays,
    save_calibration,
    write_samples,
)
from shunjun_drake.camera.config import Distractor, SimCamera
from shunjun_drake.camera.frames import CameraFrame, Intrinsics
from shunjun_drake.camera.recording import RecordingWriter, load_recording
from shunjun_drake.errors import ShunjunError
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.perception import DetectorConfig, detect_targets, load_detector_config
from shunjun_drake.planning.waypoints import WAYPOINTS_FILE, load_waypoints
from shunjun_drake.robot import RobotParams, load_robot_params, seed_measured
from shunjun_drake.station.scenario import Scenario, controller_robot, load_scenario

#: (case, corruption) -> Counter of outcomes, printed when the module ends.
TALLY: dict = collections.defaultdict(collections.Counter)

FAST = settings(max_examples=20, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])
SWEEP = settings(max_examples=250, deadline=None, database=None,
                 suppress_health_check=[HealthCheck.too_slow])


# --- the valid files -------------------------------------------------------------------
def _calibration() -> Calibration:
    return Calibration(robot_name="nominal", rotation_vector_rad=[0.01, 0.19, -0.07],
                       translation_m=[0.13, 0.16, 0.17], scale_y=1.01, scale_z=1.002,
                       upper_arm_m=0.124, lower_arm_m=0.123, wrist_to_tip_m=0.312,
                       joint_offsets_rad=[0.0, 0.036, -0.028, 0.023, -0.053],
                       std={n: 0.001 for n in PARAMETER_NAMES})


def _frame(h=6, w=8) -> CameraFrame:
    rng = np.random.default_rng(0)
    return CameraFrame(0.0, rng.integers(0, 255, (12, 16, 3), dtype=np.uint8),
                       rng.integers(0, 255, (h, w, 3), dtype=np.uint8),
                       rng.uniform(0.2, 1.0, (h, w)).astype(np.float32),
                       rng.random((h, w), dtype=np.float32),
                       rng.normal(size=(h, w, 6)).astype(np.float32))


def _write_recording(folder: Path) -> None:
    writer = RecordingWriter(folder, depth=Intrinsics.from_fov_x(8, 6, 74.0),
                             color=Intrinsics.from_fov_x(16, 12, 63.2), rate_hz=30.0)
    writer.write(_frame())


def _samples_text(tmp: Path) -> str:
    rng = np.random.default_rng(1)
    samples = [CalibrationSample(q_commanded=list(rng.uniform(-1, 1, 5)),
                                 q_measured=list(rng.uniform(-1, 1, 5)),
                                 marker_C=list(rng.uniform(-0.3, 0.6, 3)), time_s=float(k))
               for k in range(4)]
    write_samples(tmp / "s.jsonl", SamplesHeader(robot="nominal", camera="sim"), samples)
    return (tmp / "s.jsonl").read_text()


# --- what each load is used for (a correct load must survive it) --------------------------
def _use_scenario(s: Scenario) -> None:
    s.opponent.X_WO()
    s.camera_pose.X_AC()
    controller_robot(s)
    if isinstance(s.servos, IcsServos):
        for m in s.servos.joint_maps():
            m.to_rad(m.to_ics(0.1))
    if isinstance(s.camera, SimCamera):
        Intrinsics.from_fov_x(s.camera.depth_width, s.camera.depth_height,
                              s.camera.depth_fov_x_deg).camera_info()


def _use_robot(r: RobotParams) -> None:
    q = np.clip(np.zeros(5), r.lower, r.upper)
    r.check_command(q)
    assert np.all(np.isfinite(forward_kinematics(q, r.link_lengths_m, r.offsets)[-1]))


def _use_calibration(c: Calibration) -> None:
    assert np.all(np.isfinite(c.transform().to_arm([0.0, 0.0, 0.5])))
    apply_calibration(RobotParams(name=c.robot_name), c)


def _use_samples(result) -> None:
    _, samples = result
    if samples:
        samples_to_arrays(samples)


_CLOUD = np.random.default_rng(2).normal([0, 0, 0.5, 128, 128, 128], [0.1, 0.1, 0.1, 60, 60, 60],
                                         size=(12, 16, 6)).astype(np.float32)


def _use_detector(cfg: DetectorConfig) -> None:
    detect_targets(_CLOUD, cfg)


def _use_recording(rec) -> None:
    assert rec.frames and rec.frames[0].point_cloud_C.shape[-1] == 6


def _use_waypoints(wp) -> None:
    wp.validate(seed_measured())
    for tech in wp.techniques:
        for side in wp.sides(tech):
            wp.windups(tech, side)


@dataclasses.dataclass
class Case:
    """One loader: its valid file, how to load it, what a load is used for."""
    name: str
    kind: str                        # "yaml", "json" (samples: JSON lines) or "npz"
    make: object                     # tmp dir -> the valid file's bytes
    load: object                     # path -> loaded object
    use: object                      # loaded object -> None (raises if unusable)
    subtree: tuple = ()              # where structured changes go (IcsServos: servos)
    signed: bool = False             # a calibration: re-sign after a structured change
    file: str = "f.yaml"             # the file's name (in a replay folder: meta.json, frame)
    folder: bool = False             # load the folder, not the file

    def __repr__(self) -> str:
        return self.name


class _Base(dict):
    """case name -> (work dir, the valid file's bytes); short in hypothesis' reports."""

    def __repr__(self) -> str:
        return "base"


def _text(obj) -> object:
    return lambda tmp: yaml_dump_typed(obj).encode()


def _saved_calibration(tmp: Path) -> bytes:
    save_calibration(_calibration(), tmp / "c.yaml")
    return (tmp / "c.yaml").read_bytes()


def _recording_file(name: str):
    def make(tmp: Path) -> bytes:
        _write_recording(tmp / "base_rec")
        return (tmp / "base_rec" / name).read_bytes()
    return make


CASES = [
    Case("scenario", "yaml", _text(Scenario(camera=SimCamera(distractors=[Distractor()]))),
         load_scenario, _use_scenario),
    Case("IcsServos in a scenario", "yaml",
         _text(Scenario(servos=IcsServos(stretch=[60] * 5, speed=[100] * 5))),
         load_scenario, _use_scenario, subtree=("servos",)),
    Case("robot", "yaml", _text(seed_measured()), load_robot_params, _use_robot),
    Case("calibration", "yaml", _saved_calibration, load_calibration, _use_calibration,
         signed=True),
    Case("samples", "json", lambda tmp: _samples_text(tmp).encode(), read_samples, _use_samples,
         file="s.jsonl"),
    Case("detector config", "yaml",
         _text(DetectorConfig(workspace_min_C=[-1, -1, 0], workspace_max_C=[1, 1, 2])),
         load_detector_config, _use_detector),
    Case("replay meta.json", "json", _recording_file("meta.json"), load_recording,
         _use_recording, file="meta.json", folder=True),
    Case("replay frame", "npz", _recording_file("frame_000000.npz"), load_recording,
         _use_recording, file="frame_000000.npz", folder=True),
    Case("waypoints", "yaml", lambda tmp: WAYPOINTS_FILE.read_bytes(), load_waypoints,
         _use_waypoints),
]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """case name -> (work dir, the valid file's bytes)."""
    out = _Base()
    for case in CASES:
        tmp = tmp_path_factory.mktemp(re.sub(r"\W", "_", case.name))
        out[case.name] = (tmp, case.make(tmp))
    return out


@pytest.fixture(scope="module", autouse=True)
def tally(request):
    """Print the cases per outcome when the module ends (-v: per loader and corruption)."""
    yield
    reporter = request.config.pluginmanager.get_plugin("terminalreporter")
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    if reporter is None or capture is None or not TALLY:
        return
    totals = collections.Counter()
    for counts in TALLY.values():
        totals.update(counts)
    lines = [f"loader corruption cases: {sum(totals.values())}: "
             + ", ".join(f"{n} {k}" for k, n in sorted(totals.items()))]
    if request.config.get_verbosity() > 0:
        lines += [f"  {case:24s} {corruption:10s} " + ", ".join(
            f"{n} {k}" for k, n in sorted(counts.items()))
            for (case, corruption), counts in sorted(TALLY.items())]
    with capture.global_and_fixture_disabled():
        reporter.write_line("")
        for line in lines:
            reporter.write_line(line)


# --- running one damaged file ------------------------------------------------------------
_SERIAL = iter(range(10**9))


def _outcome(case: Case, tmp: Path, data: bytes | dict) -> str:
    """Write the damaged file, load it, and say how that ended."""
    work = tmp / f"run{next(_SERIAL)}"
    if case.folder:
        shutil.copytree(tmp / "base_rec", work)
    else:
        work.mkdir()
    path = work / case.file
    if isinstance(data, dict):
        np.savez(path, **data)
    else:
        path.write_bytes(data)
    target = work if case.folder else path
    try:
        case.use(case.load(target))
        outcome = "loads"
    except ShunjunError as e:
        text = str(e)
        if re.search(r":\d+(:\d+)?: ", text):
            outcome = "errors at file:line[:col]"
        elif re.search(r"`[^`]+`", text):
            outcome = "errors naming a field"
        else:
            assert path.name in text or str(work) in text, f"the error names no place: {text}"
            outcome = "errors naming the file"
    finally:
        shutil.rmtree(work)
    return outcome


def _record(case: Case, corruption: str, outcome: str) -> None:
    TALLY[(case.name, corruption)][outcome] += 1


# --- corruptions -------------------------------------------------------------------------
def _truncate(draw, raw: bytes) -> bytes:
    return raw[:draw(st.integers(0, len(raw) - 1))]


def _flip(draw, raw: bytes) -> bytes:
    out = bytearray(raw)
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(out) - 1))
        out[i] ^= 1 << draw(st.integers(0, 7))
    return bytes(out)


WRONG_TYPES = ["abc", "", True, None, [], {}, [1, 2], {"x": 1}, "1e999", "nan", 3, -1, 0.5,
               "2026-12-15", [[1.0]]]
NON_FINITE = [float("nan"), float("inf"), -float("inf")]
HUGE = [1e300, -1e300, 10**30, -(10**30), 2**64, 5e-324, 1e-300]


def _places(node, path=()):
    """Every (path, value) in a plain document, containers included, tags excluded."""
    yield path, node
    if isinstance(node, dict):
        for k, v in node.items():
            if k != "_tag":
                yield from _places(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _places(v, (*path, i))


def _set(doc, path, value):
    node = doc
    for k in path[:-1]:
        node = node[k]
    if value is _DROP:
        del node[path[-1]]
    else:
        node[path[-1]] = value


_DROP = object()


def _change(draw, doc, corruption: str, subtree: tuple):
    """doc with one value (under subtree) replaced as `corruption` says."""
    doc = copy.deepcopy(doc)
    places = [(p, v) for p, v in _places(doc) if p and p[:len(subtree)] == subtree
              and p[0] != "content_sha256"]         # a calibration's signature: signed anew
    if corruption == "wrong type":
        path, _ = draw(st.sampled_from(places))
        value = draw(st.sampled_from(WRONG_TYPES))
    elif corruption == "drop a key":
        path, _ = draw(st.sampled_from([(p, v) for p, v in places if isinstance(p[-1], str)]))
        value = _DROP
    else:
        numbers = [(p, v) for p, v in places if isinstance(v, (int, float))
                   and not isinstance(v, bool)]
        path, _ = draw(st.sampled_from(numbers))
        value = draw(st.sampled_from(NON_FINITE if corruption == "NaN/inf" else HUGE))
    _set(doc, path, value)
    return doc


def _resigned(text: str) -> str:
    body = "".join(ln for ln in text.splitlines(keepends=True)
                   if not ln.startswith("content_sha256:"))
    return body + f"content_sha256: {hashlib.sha256(body.encode()).hexdigest()}\n"


def _structured(draw, case: Case, raw: bytes, corruption: str) -> bytes | dict:
    if case.kind == "npz":
        return _changed_arrays(draw, raw, corruption)
    if case.kind == "json" and case.file.endswith(".jsonl"):
        lines = raw.decode().splitlines()
        i = draw(st.integers(0, len(lines) - 1))
        lines[i] = json.dumps(_change(draw, json.loads(lines[i]), corruption, ()))
        return ("\n".join(lines) + "\n").encode()
    if case.kind == "json":
        return json.dumps(_change(draw, json.loads(raw), corruption, ())).encode()
    text = raw.decode()
    header = "".join(ln for ln in text.splitlines(keepends=True) if ln.startswith("#"))
    doc = _change(draw, yaml_load_data(text), corruption, case.subtree)
    out = header + yaml_dump(doc)
    return (_resigned(out) if case.signed else out).encode()


def _changed_arrays(draw, raw: bytes, corruption: str) -> dict:
    with np.load(io.BytesIO(raw)) as z:
        arrays = {k: z[k] for k in z.files}
    key = draw(st.sampled_from(sorted(arrays)))
    a = arrays[key]
    if corruption == "drop a key":
        del arrays[key]
    elif corruption == "wrong type":
        arrays[key] = draw(st.sampled_from([
            a.astype(np.complex64), np.full(a.shape, "x"), a.reshape(-1),
            np.atleast_1d(a)[..., :1], np.zeros((0,)), a.astype(np.bool_)]))
    else:
        value = draw(st.sampled_from(NON_FINITE if corruption == "NaN/inf"
                                     else [1e30, -1e30, 3e38, 255, -255]))
        out = np.array(a, dtype=np.float64)          # an integer array becomes a float one
        flat = out.reshape(-1)
        if flat.size:
            flat[draw(st.integers(0, flat.size - 1))] = value
        arrays[key] = out.astype(a.dtype) if a.dtype.kind == "f" else out
    return arrays


BYTES = {"truncated": _truncate, "bit flips": _flip}
STRUCTURED = ("wrong type", "NaN/inf", "huge", "drop a key")


def _run(case: Case, base, corruption: str, data) -> None:
    tmp, raw = base[case.name]
    if corruption in BYTES:
        damaged = BYTES[corruption](data.draw, raw)
    else:
        damaged = _structured(data.draw, case, raw, corruption)
    _record(case, corruption, _outcome(case, tmp, damaged))


_IDS = [c.name for c in CASES]


@pytest.mark.parametrize("corruption", [*BYTES, *STRUCTURED])
@pytest.mark.parametrize("case", CASES, ids=_IDS)
@FAST
@given(data=st.data())
def test_a_damaged_file_is_refused_by_name_or_loads_correctly(case, corruption, base, data):
    _run(case, base, corruption, data)


@pytest.mark.slow
@pytest.mark.parametrize("corruption", [*BYTES, *STRUCTURED])
@pytest.mark.parametrize("case", CASES, ids=_IDS)
@SWEEP
@given(data=st.data())
def test_sweep_a_damaged_file_is_refused_by_name_or_loads_correctly(case, corruption, base, data):
    _run(case, base, corruption, data)


@pytest.mark.parametrize("case", CASES, ids=_IDS)
def test_the_valid_files_load(case, base):
    tmp, raw = base[case.name]
    assert _outcome(case, tmp, raw) == "loads"
