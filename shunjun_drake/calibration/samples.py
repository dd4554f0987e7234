"""Calibration samples and their crash-safe file format.

A samples file is JSON lines: a header line naming the format, the robot and
the camera, then one line per sample, appended as each sample is taken and
flushed + fsync'd, so a crash keeps everything recorded so far. Resuming is
reading the file back and appending to it.
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from shunjun_drake.atomic import atomic_path
from shunjun_drake.config import check, from_plain, parse_json, read_text, spec
from shunjun_drake.errors import CalibrationError, ConfigError, ModelFileError
from shunjun_drake.robot import NUM_JOINTS, PER_JOINT

log = logging.getLogger(__name__)

SAMPLES_FORMAT = "shunjun-calibration-samples"
SAMPLES_VERSION = 1


#: Bounds of a sample: servo angles within +-pi, the marker within 10 m of the
#: camera; NaN is allowed (a missed detection; the solver refuses it by index).
_ANGLES = spec(-math.pi - 1e-9, math.pi + 1e-9, "rad", nan=True, **PER_JOINT)


@dataclass
class CalibrationSample:
    """One pose: what was commanded, what the servos read, where the marker was seen."""

    q_commanded: list[float] = field(metadata=_ANGLES)   # (5,) servo angles sent [rad]
    q_measured: list[float] = field(metadata=_ANGLES)    # (5,) servo angles read back [rad]
    # (3,) marker centre in the camera frame [m]
    marker_C: list[float] = field(metadata=spec(-10, 10, "m", n=3, nan=True))
    confidence: float = field(default=1.0, metadata=spec(0, 1))    # detector confidence
    # When it was taken (simulation or wall time, before the year 2286) [s].
    time_s: float = field(default=0.0, metadata=spec(0, 1e10, "s"))
    # Index of the pose in the collection's generated poses, so a resume continues after
    # the last pose tried; None in files written before it was recorded.
    pose_index: int | None = field(default=None, metadata=spec(0, 1000000))

    def validate(self, where: str = "sample") -> "CalibrationSample":
        return check(self, where, error=CalibrationError, fix=_FIX)


@dataclass
class SamplesHeader:
    """First line of a samples file."""

    # RobotParams.name the samples were taken with
    robot: str = field(metadata=spec(nonempty=True))
    camera: str = "camera"       # camera backend's name
    # The camera's identity (its serial; "sim" for the simulated camera; "" unknown).
    camera_serial: str = ""
    format: str = SAMPLES_FORMAT
    version: int = SAMPLES_VERSION
    num_joints: int = NUM_JOINTS
    note: str = ""

    def cross_checks(self):
        if self.format != SAMPLES_FORMAT or self.version != SAMPLES_VERSION:
            yield "format", (f"format {self.format!r} version {self.version} is not "
                             f"{SAMPLES_FORMAT!r} version {SAMPLES_VERSION}")
        if self.num_joints != NUM_JOINTS:
            yield "num_joints", (f"samples are for a {self.num_joints}-joint arm; this arm has "
                                 f"{NUM_JOINTS}")


_FIX = "Fix or delete that line, or collect the samples again."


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
            old, self.existing = read_samples(self.path, robot=header.robot)
            if old.camera_serial and header.camera_serial != old.camera_serial:
                raise CalibrationError(
                    f"samples file {self.path} was taken with camera {old.camera_serial!r}, "
                    f"not {header.camera_serial!r}; collect into a new file for this camera")
            _drop_partial_line(self.path)
            self._file = open(self.path, "a", encoding="utf-8")
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            check(header, str(self.path), error=CalibrationError, fix=_FIX)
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
    """Write a whole samples file, replacing `path` at once."""
    with atomic_path(path) as tmp, SamplesWriter(tmp, header) as w:
        for s in samples:
            w.append(s)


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
    lines = read_text(p, "samples").splitlines()
    if not lines:
        raise CalibrationError(f"samples file {p} is empty")
    head = parse_json(lines[0], str(p), error=CalibrationError)
    if not isinstance(head, dict):
        raise CalibrationError(f"{p}:1: the first line is not a samples header; expected "
                               f'{{"format": "{SAMPLES_FORMAT}", "robot": ...}}')
    header = from_plain(SamplesHeader, head, f"{p}:1", error=CalibrationError, fix=_FIX)
    if robot is not None and header.robot != robot:
        raise CalibrationError(f"{p}: samples were taken with robot {header.robot!r}, not "
                               f"{robot!r}; use that robot's model or collect new samples")
    samples = []
    for i, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        try:
            value = parse_json(line, str(p), error=CalibrationError, line=i)
        except CalibrationError:
            if i == len(lines) and not line.endswith("}"):
                log.warning("%s: dropped a truncated last line", p)
                continue
            raise
        samples.append(from_plain(CalibrationSample, value, f"{p}:{i}", error=CalibrationError,
                                  fix=_FIX))
    return header, samples
