"""Calibration samples and their crash-safe file format.

A samples file is JSON lines: a header line naming the format, the robot and
the camera, then one line per sample, appended as each sample is taken and
flushed + fsync'd, so a crash keeps everything recorded so far. Resuming is
reading the file back and appending to it.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from shunjun_drake.errors import CalibrationError, ConfigError, ModelFileError
from shunjun_drake.robot import NUM_JOINTS

log = logging.getLogger(__name__)

SAMPLES_FORMAT = "shunjun-calibration-samples"
SAMPLES_VERSION = 1


@dataclass
class CalibrationSample:
    """One pose: what was commanded, what the servos read, where the marker was seen."""

    q_commanded: list[float]     # (5,) servo angles sent [rad]
    q_measured: list[float]      # (5,) servo angles read back [rad]
    marker_C: list[float]        # (3,) marker centre in the camera frame [m]
    confidence: float = 1.0      # detector confidence in [0, 1]
    time_s: float = 0.0          # when it was taken (simulation or wall time) [s]
    # Index of the pose in the collection's generated poses, so a resume continues after
    # the last pose tried; None in files written before it was recorded.
    pose_index: int | None = None

    def validate(self, where: str = "sample") -> "CalibrationSample":
        for name, n in (("q_commanded", NUM_JOINTS), ("q_measured", NUM_JOINTS), ("marker_C", 3)):
            v = getattr(self, name)
            if len(v) != n:
                raise CalibrationError(f"{where}: `{name}` has {len(v)} entries, expected {n}")
        if self.pose_index is not None and (type(self.pose_index) is not int or self.pose_index < 0):
            raise CalibrationError(f"{where}: `pose_index` = {self.pose_index!r} must be an "
                                   f"integer >= 0")
        return self


@dataclass
class SamplesHeader:
    """First line of a samples file."""

    robot: str                   # RobotParams.name the samples were taken with
    camera: str = "camera"       # camera name / serial
    format: str = SAMPLES_FORMAT
    version: int = SAMPLES_VERSION
    num_joints: int = NUM_JOINTS
    note: str = ""


def samples_to_arrays(samples: list[CalibrationSample]) -> tuple[np.ndarray, np.ndarray]:
    """(q_measured (N, 5), marker_C (N, 3)) as float arrays."""
    if not samples:
        raise CalibrationError("no calibration samples; collect some with `shunjun calibrate collect`")
    q = np.array([s.q_measured for s in samples], dtype=float).reshape(len(samples), -1)
    m = np.array([s.marker_C for s in samples], dtype=float).reshape(len(samples), -1)
    if q.shape[1] != NUM_JOINTS or m.shape[1] != 3:
        raise CalibrationError(f"samples have {q.shape[1]} joint angles and {m.shape[1]} marker "
                               f"coordinates; expected {NUM_JOINTS} and 3")
    return q, m


def _json_default(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"cannot write {type(v).__name__} to a samples file")


class SamplesWriter:
    """Append samples to a file, one fsync'd JSON line each (a context manager).

    Opening an existing file with ``resume=True`` checks its header against
    ``header`` (same robot, format and joint count) and appends after it;
    without resume an existing file is an error rather than being overwritten.
    """

    def __init__(self, path: str | os.PathLike, header: SamplesHeader, *, resume: bool = False):
        self.path = Path(path)
        self.header = header
        self.existing: list[CalibrationSample] = []
        if self.path.exists() and self.path.stat().st_size > 0:
            if not resume:
                raise ConfigError(f"samples file {self.path} exists; pass --resume to continue "
                                  f"it or choose another path")
            _, self.existing = read_samples(self.path, robot=header.robot)
            _drop_partial_line(self.path)
            self._file = open(self.path, "a", encoding="utf-8")
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "w", encoding="utf-8")
            self._write(asdict(header))

    def _write(self, obj: dict) -> None:
        self._file.write(json.dumps(obj, default=_json_default, allow_nan=True) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def append(self, sample: CalibrationSample) -> None:
        self._write(asdict(sample.validate()))
        self.existing.append(sample)

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> "SamplesWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _drop_partial_line(path: Path) -> None:
    """Cut a crash's unterminated last line so appends start on a fresh line."""
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with open(path, "r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


def write_samples(path: str | os.PathLike, header: SamplesHeader,
                  samples: list[CalibrationSample]) -> None:
    """Write a whole samples file, replacing `path` at once (a temporary file, then os.replace)."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        with SamplesWriter(tmp, header) as w:
            for s in samples:
                w.append(s)
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)


def read_samples(path: str | os.PathLike, *, robot: str | None = None
                 ) -> tuple[SamplesHeader, list[CalibrationSample]]:
    """Read a samples file; check it was taken with ``robot`` when given.

    A truncated last line (a crash mid-write) is dropped with a warning.
    Samples with NaN entries are kept; the solver refuses them by index.
    """
    p = Path(path)
    if not p.is_file():
        raise ModelFileError(f"samples file {p} does not exist; record one with "
                             f"`shunjun calibrate collect -o {p}`")
    lines = p.read_text(encoding="utf-8").splitlines()
    if not lines:
        raise CalibrationError(f"samples file {p} is empty")
    try:
        head = json.loads(lines[0])
        header = SamplesHeader(**head)
    except (json.JSONDecodeError, TypeError) as e:
        raise CalibrationError(f"{p}: the first line is not a samples header ({e}); expected "
                               f'{{"format": "{SAMPLES_FORMAT}", "robot": ...}}') from e
    if header.format != SAMPLES_FORMAT or header.version != SAMPLES_VERSION:
        raise CalibrationError(f"{p}: format {header.format!r} version {header.version} is not "
                               f"{SAMPLES_FORMAT!r} version {SAMPLES_VERSION}")
    if header.num_joints != NUM_JOINTS:
        raise CalibrationError(f"{p}: samples are for a {header.num_joints}-joint arm; this "
                               f"arm has {NUM_JOINTS}")
    if robot is not None and header.robot != robot:
        raise CalibrationError(f"{p}: samples were taken with robot {header.robot!r}, not "
                               f"{robot!r}; use that robot's model or collect new samples")
    samples = []
    for i, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        try:
            samples.append(CalibrationSample(**json.loads(line)).validate(f"{p}:{i}"))
        except json.JSONDecodeError as e:
            if i == len(lines):
                log.warning("%s: dropped a truncated last line (%s)", p, e)
                continue
            raise CalibrationError(f"{p}:{i}: not a JSON sample ({e})") from e
        except TypeError as e:
            raise CalibrationError(f"{p}:{i}: not a calibration sample ({e})") from e
    return header, samples
