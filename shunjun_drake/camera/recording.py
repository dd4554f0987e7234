"""Recordings: the replay folder format, RecordingWriter, FrameRecorder and load_recording.

Replay folder format (version 1)::

    <folder>/meta.json          {"format": "shunjun-rgbd", "version": 1,
                                 "rate_hz": 30.0, "scale": [sx, sy, sz],
                                 "depth_intrinsics": {width, height, fx, fy, cx, cy},
                                 "color_intrinsics": {...}, "source": "..."}
    <folder>/frame_000000.npz   time_s () float64 [s];
                                color (480, 640, 3) uint8;
                                color_registered (240, 320, 3) uint8;
                                depth_m (240, 320) float32, NaN = no return;
                                confidence (240, 320) float32 in [0, 1];
                                point_cloud_C (240, 320, 6) float32 (optional:
                                without it the cloud is back-projected from
                                depth_m with the depth intrinsics and scaled by
                                meta's scale).

Each file is written to a temporary name and renamed into place, so a crash
leaves every frame written before it intact and readable. Any backend can be
recorded, and a real camera's driver that writes the same files can be
replayed (``!ReplayCamera``, camera/sources.py).
"""

import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from shunjun_drake.atomic import atomic_path
from shunjun_drake.camera.frames import CameraFrame, Intrinsics, organized_cloud
from shunjun_drake.config import from_plain, parse_json, read_text, spec
from shunjun_drake.errors import ConfigError, PerceptionError

log = logging.getLogger(__name__)

FORMAT_NAME = "shunjun-rgbd"
FORMAT_VERSION = 1


def _atomic_write(path: Path, write) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        write(fh)


class RecordingWriter:
    """Writes a recording folder: meta.json at once, then one atomic .npz per frame."""

    def __init__(self, folder: str | os.PathLike, *, depth: Intrinsics, color: Intrinsics,
                 rate_hz: float, scale=(1.0, 1.0, 1.0), source: str = "",
                 store_cloud: bool = True):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        existing = sorted(self.folder.glob("frame_*.npz"))
        if existing:
            raise PerceptionError(f"recording folder {self.folder} already holds "
                                  f"{len(existing)} frames; record into a new folder or "
                                  f"delete them first")
        self._next = 0
        self._store_cloud = store_cloud
        meta = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "rate_hz": float(rate_hz),
                "scale": [float(s) for s in scale], "depth_intrinsics": depth.to_dict(),
                "color_intrinsics": color.to_dict(), "source": source}
        text = json.dumps(meta, indent=1).encode()
        _atomic_write(self.folder / "meta.json", lambda fh: fh.write(text))

    @property
    def count(self) -> int:
        return self._next

    def write(self, frame: CameraFrame) -> Path:
        arrays = dict(time_s=np.float64(frame.time_s), color=frame.color,
                      color_registered=frame.color_registered, depth_m=frame.depth_m,
                      confidence=frame.confidence)
        if self._store_cloud:
            arrays["point_cloud_C"] = frame.point_cloud_C
        path = self.folder / f"frame_{self._next:06d}.npz"
        _atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))
        self._next += 1
        return path


class FrameRecorder(LeafSystem):
    """Saves every camera frame it sees to a recording folder (a periodic publish).

    .. pydrake_system::

        name: FrameRecorder
        input_ports:
        - camera_frame

    Connect ``camera_frame`` of any CameraSource. It samples half a period
    after each camera update (Drake runs a publish before an update due at
    the same time) and skips a frame whose time stamp it has written already.
    Errors while writing are logged and counted (``errors``), never raised
    into the simulation.
    """

    def __init__(self, writer: RecordingWriter, *, rate_hz: float, max_frames: int | None = None):
        super().__init__()
        self._writer, self._max = writer, max_frames
        self.errors = 0
        self._last_time = -math.inf
        self._port = self.DeclareAbstractInputPort(
            "camera_frame", AbstractValue.Make(CameraFrame(0, *([np.zeros(0)] * 5))))
        self.DeclarePeriodicPublishEvent(1.0 / rate_hz, 0.5 / rate_hz, self._publish)

    @property
    def count(self) -> int:
        return self._writer.count

    def _publish(self, context):
        if self._max is not None and self._writer.count >= self._max:
            return
        try:
            frame = self._port.Eval(context)
            if frame.time_s <= self._last_time or frame.depth_m.size == 0:
                return
            self._writer.write(frame)
            self._last_time = frame.time_s
        except Exception as e:  # a full disk must not stop the robot
            self.errors += 1
            log.error("recording frame at t=%.3f s to %s failed: %s", context.get_time(),
                      self._writer.folder, e)


@dataclass
class RecordingMeta:
    """A replay folder's meta.json (read with config.from_plain: every field checked)."""
    format: str = field(metadata=spec(choices=(FORMAT_NAME,)))
    version: int = field(metadata=spec(choices=(FORMAT_VERSION,)))
    # Frame rate [Hz].
    rate_hz: float = field(metadata=spec(0, 1000, "Hz", lo_open=True))
    depth_intrinsics: Intrinsics
    color_intrinsics: Intrinsics
    # The camera's per-axis scale error (x, y, z), within (0.5, 2) as a calibration's.
    scale: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0],
                               metadata=spec(0.5, 2, n=3, lo_open=True, hi_open=True))
    # Where the frames came from (free text).
    source: str = ""


@dataclass
class Recording:
    """A recording folder read into memory and checked (load_recording)."""
    folder: Path
    rate_hz: float
    scale: np.ndarray
    depth_intrinsics: Intrinsics
    color_intrinsics: Intrinsics
    times_s: np.ndarray
    frames: list[CameraFrame]


def _load_frame(path: Path, depth: Intrinsics, color: Intrinsics, scale) -> CameraFrame:
    h, w = depth.height, depth.width
    expected = {"color": ((color.height, color.width, 3), np.uint8),
                "color_registered": ((h, w, 3), np.uint8),
                "depth_m": ((h, w), np.floating), "confidence": ((h, w), np.floating)}
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:
        raise PerceptionError(f"replay frame {path} is not a readable .npz file ({e}); "
                              f"delete it or re-record") from e
    missing = [k for k in ("time_s", *expected) if k not in data]
    if missing:
        raise PerceptionError(f"replay frame {path} lacks the arrays {missing} (it has "
                              f"{sorted(data)}); see shunjun_drake/camera/recording.py for the format")
    for k, (shape, dtype) in expected.items():
        a = data[k]
        if a.shape != shape or not np.issubdtype(a.dtype, dtype):
            raise PerceptionError(f"replay frame {path}: `{k}` has shape {a.shape} dtype "
                                  f"{a.dtype}, meta.json's intrinsics need {shape} "
                                  f"{dtype.__name__}")
    t = data["time_s"]
    if t.shape != () or t.dtype.kind not in "fiu" or not np.isfinite(t):
        raise PerceptionError(f"replay frame {path}: `time_s` must be one finite number, got "
                              f"{t!r}")
    depth_m = data["depth_m"].astype(np.float32)
    conf = data["confidence"].astype(np.float32)
    with np.errstate(invalid="ignore"):
        if np.isinf(depth_m).any() or (depth_m < 0).any():
            raise PerceptionError(f"replay frame {path}: `depth_m` holds values that are not "
                                  f"a depth (>= 0 m, NaN for no return); re-record it")
        if np.isinf(conf).any() or (conf < 0).any() or (conf > 1).any():
            raise PerceptionError(f"replay frame {path}: `confidence` holds values outside "
                                  f"[0, 1]; re-record it")
    if "point_cloud_C" in data:
        cloud = data["point_cloud_C"]
        if cloud.shape != (h, w, 6) or not np.issubdtype(cloud.dtype, np.floating):
            raise PerceptionError(f"replay frame {path}: `point_cloud_C` has shape "
                                  f"{cloud.shape} dtype {cloud.dtype}, expected {(h, w, 6)} "
                                  f"floating")
        cloud = cloud.astype(np.float32)
        if np.isinf(cloud).any():
            raise PerceptionError(f"replay frame {path}: `point_cloud_C` holds infinite "
                                  f"values (NaN marks an invalid point); re-record it")
    else:
        z_true = depth_m / np.float32(scale[2])
        cloud = organized_cloud(z_true, data["color_registered"], np.isfinite(depth_m), depth,
                                scale)
    return CameraFrame(float(data["time_s"]), data["color"], data["color_registered"], depth_m,
                       conf, cloud)


def load_recording(folder: str | os.PathLike) -> Recording:
    """Read and check a recording folder; PerceptionError names the file and the problem.

    meta.json is read into RecordingMeta (config.from_plain), so every field is
    checked against its bounds; each frame's arrays are checked for shape,
    dtype and values.

    A relative ``folder`` is relative to the working directory.
    """
    if not folder:
        raise PerceptionError("ReplayCamera `folder` is empty; set it to a folder written by "
                              "`shunjun perceive record`")
    folder = Path(folder)
    meta_path = folder / "meta.json"
    if not folder.is_dir():
        raise PerceptionError(f"replay folder {folder} does not exist; record one with "
                              f"`shunjun perceive record -o {folder}`")
    if not meta_path.is_file():
        raise PerceptionError(f"replay folder {folder} has no meta.json; it is not a recording "
                              f"(record one with `shunjun perceive record`)")
    try:
        meta = parse_json(read_text(meta_path, "meta.json"), str(meta_path), error=PerceptionError)
    except ConfigError as e:        # a byte that is not UTF-8
        raise PerceptionError(str(e)) from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise PerceptionError(f"{meta_path}: `format` must be \"{FORMAT_NAME}\", got "
                              f"{meta.get('format') if isinstance(meta, dict) else meta!r}")
    if meta.get("version") != FORMAT_VERSION:
        raise PerceptionError(f"{meta_path}: `version` {meta.get('version')!r} is not supported "
                              f"(this build reads version {FORMAT_VERSION})")
    m = from_plain(RecordingMeta, meta, str(meta_path), error=PerceptionError,
                   fix="Fix meta.json or record the folder again.")
    depth, color, rate = m.depth_intrinsics, m.color_intrinsics, m.rate_hz
    scale = np.asarray(m.scale, float)
    paths = sorted(folder.glob("frame_*.npz"))
    if not paths:
        raise PerceptionError(f"replay folder {folder} has meta.json but no frame_*.npz files")
    frames = [_load_frame(p, depth, color, scale) for p in paths]
    times = np.array([f.time_s for f in frames])
    if np.any(np.diff(times) <= 0):
        i = int(np.argmax(np.diff(times) <= 0))
        raise PerceptionError(f"replay frame {paths[i + 1]}: time_s {times[i + 1]} does not "
                              f"increase after {paths[i]}'s {times[i]}")
    return Recording(folder, rate, scale, depth, color, times, frames)
