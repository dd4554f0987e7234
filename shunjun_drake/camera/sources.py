"""CameraSource: a DS325-like ToF RGB-D camera, simulated (Drake's renderer) or replayed.

Backends (``scenario.camera``, camera_config.py):

* ``!SimCamera {...}`` renders the scene with two Drake ``RgbdSensor``s on the
  camera's optical frame C (one for depth and the colour registered to it at
  the depth intrinsics, one for the 640x480 colour camera) and applies a ToF
  noise model (:func:`tof_measurement`).
* ``!ReplayCamera {folder: ...}`` plays back frames recorded with
  :class:`FrameRecorder` / :class:`RecordingWriter` (format below), from any
  backend, including a real camera whose driver writes the same files.

Ports (the same for every backend; all sampled at the camera rate, held in
state, so no output depends directly on an input):

* ``color_image`` -- ImageRgba8U, colour camera (640x480).
* ``depth_image`` -- ImageDepth32F [m] on the depth grid (320x240): the
  measured z (scale error and noise included); NaN where there is no return.
* ``confidence_image`` -- ImageGrey8U, 0..255 = confidence 0..1.
* ``point_cloud_C`` -- AbstractValue of a float32 numpy array (240, 320, 6),
  organized like the depth image: x, y, z [m] in C (x right, y down, z out of
  the lens), then r, g, b in 0..255 from the registered colour. Points whose
  confidence is below ``min_confidence`` or with no return are NaN in x, y, z.
* ``camera_frame`` -- AbstractValue of :class:`CameraFrame` (all of the above
  plus the time stamp), for recorders and viewers.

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
leaves every frame written before it intact and readable.
"""


import json
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Box,
    ClippingRange,
    ColorRenderCamera,
    Cylinder,
    DepthRange,
    DepthRenderCamera,
    GeometryInstance,
    MakePhongIllustrationProperties,
    MakeRenderEngineVtk,
    PerceptionProperties,
    RenderCameraCore,
    RenderEngineVtkParams,
    Rgba,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import ConstantValueSource
from pydrake.systems.sensors import CameraInfo, ImageDepth32F, ImageGrey8U, ImageRgba8U, RgbdSensor

from shunjun_drake.camera.config import Distractor, NoCamera, ReplayCamera, SimCamera
from shunjun_drake.errors import ConfigError, PerceptionError
from shunjun_drake.rules import TARGET_KINDS

log = logging.getLogger(__name__)

RENDERER_NAME = "shunjun_vtk"
FORMAT_NAME = "shunjun-rgbd"
FORMAT_VERSION = 1


# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics [px]: u = fx x / z + cx, v = fy y / z + cy (pixel centres at integers)."""
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @staticmethod
    def from_fov_x(width: int, height: int, fov_x_deg: float) -> "Intrinsics":
        """Square pixels, centred principal point (Drake's CameraInfo convention)."""
        f = width / 2.0 / math.tan(math.radians(fov_x_deg) / 2.0)
        return Intrinsics(width, height, f, f, width / 2.0 - 0.5, height / 2.0 - 0.5)

    def camera_info(self) -> CameraInfo:
        return CameraInfo(width=self.width, height=self.height, focal_x=self.fx,
                          focal_y=self.fy, center_x=self.cx, center_y=self.cy)

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy}

    @staticmethod
    def from_dict(d: dict, where: str) -> "Intrinsics":
        keys = ("width", "height", "fx", "fy", "cx", "cy")
        if not isinstance(d, dict) or any(k not in d for k in keys):
            raise PerceptionError(f"{where} needs the keys {list(keys)}, got {d!r}")
        try:
            out = Intrinsics(int(d["width"]), int(d["height"]), float(d["fx"]),
                             float(d["fy"]), float(d["cx"]), float(d["cy"]))
        except (TypeError, ValueError) as e:
            raise PerceptionError(f"{where}: intrinsics must be numbers ({e})") from e
        if out.width <= 0 or out.height <= 0 or not (out.fx > 0 and out.fy > 0):
            raise PerceptionError(f"{where}: sizes and focal lengths must be positive, got {d!r}")
        return out

    def rays(self) -> np.ndarray:
        """(H, W, 2) of (x/z, y/z) for every pixel centre."""
        u = (np.arange(self.width, dtype=np.float32) - self.cx) / self.fx
        v = (np.arange(self.height, dtype=np.float32) - self.cy) / self.fy
        return np.stack(np.broadcast_arrays(u[None, :], v[:, None]), axis=-1)


def depth_intrinsics(cfg: SimCamera) -> Intrinsics:
    return Intrinsics.from_fov_x(cfg.depth_width, cfg.depth_height, cfg.depth_fov_x_deg)


def color_intrinsics(cfg: SimCamera) -> Intrinsics:
    return Intrinsics.from_fov_x(cfg.color_width, cfg.color_height, cfg.color_fov_x_deg)


@dataclass
class CameraFrame:
    """One RGB-D frame (see the module docstring for shapes and units)."""
    time_s: float
    color: np.ndarray             # (Hc, Wc, 3) uint8
    color_registered: np.ndarray  # (H, W, 3) uint8, on the depth grid
    depth_m: np.ndarray           # (H, W) float32, NaN = no return
    confidence: np.ndarray        # (H, W) float32 in [0, 1]
    point_cloud_C: np.ndarray     # (H, W, 6) float32: x y z [m] (NaN = invalid), r g b


def empty_frame(depth: Intrinsics, color: Intrinsics, time_s: float = 0.0) -> CameraFrame:
    """A frame with no returns (the state before the first sample)."""
    h, w = depth.height, depth.width
    cloud = np.full((h, w, 6), np.nan, np.float32)
    cloud[..., 3:] = 0
    return CameraFrame(time_s, np.zeros((color.height, color.width, 3), np.uint8),
                       np.zeros((h, w, 3), np.uint8), np.full((h, w), np.nan, np.float32),
                       np.zeros((h, w), np.float32), cloud)


# --------------------------------------------------------------------------
# The ToF model (pure functions)
def backproject(depth_m: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """(H, W) depth z [m] -> (H, W, 3) points in C (NaN stays NaN)."""
    rays = intr.rays()
    z = depth_m.astype(np.float32)
    return np.stack([rays[..., 0] * z, rays[..., 1] * z, z], axis=-1)


def organized_cloud(depth_m: np.ndarray, color_registered: np.ndarray, valid: np.ndarray,
                    intr: Intrinsics, scale=(1.0, 1.0, 1.0)) -> np.ndarray:
    """(H, W, 6) float32 cloud: diag(scale) * back-projected points, NaN where not valid.

    ``depth_m`` here is the *true-scale* depth; the scale error is applied to
    every coordinate (measured = diag(scale) true), so z of the cloud is
    ``scale[2] * depth_m``.
    """
    xyz = backproject(depth_m, intr) * np.asarray(scale, np.float32)
    xyz[~valid] = np.nan
    return np.concatenate([xyz, color_registered.astype(np.float32)], axis=-1)


def _neighbour_range(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Min and max over each pixel's 3x3 neighbourhood (edge-replicated)."""
    p = np.pad(z, 1, mode="edge")
    h, w = z.shape
    stack = np.stack([p[i:i + h, j:j + w] for i in range(3) for j in range(3)])
    return stack.min(axis=0), stack.max(axis=0)


def tof_measurement(depth_true: np.ndarray, color_registered: np.ndarray, intr: Intrinsics,
                    cfg: SimCamera, scale, rng: np.random.Generator
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Turn a rendered (ideal) depth image into a ToF measurement.

    Args:
        depth_true: (H, W) rendered depth [m]; inf / 0 / NaN = nothing in range.
        color_registered: (H, W, 3) uint8 colour on the depth grid.
        intr: the depth intrinsics.
        cfg: noise parameters (SimCamera).
        scale: the per-axis scale error (3,) of measured points in C.
        rng: the random generator for this frame.

    Returns:
        (depth_m, confidence, point_cloud_C, color_noisy): measured z [m] (NaN
        = no return), confidence in [0, 1], the (H, W, 6) organized cloud and
        the registered colour with noise (H, W, 3) uint8.

    The model: amplitude = amplitude_at_1m * albedo * cos(incidence) / z^2,
    albedo = mean colour / 255; confidence = clip(amplitude, 0, 1), times a
    random factor in [0.05, 0.5] on depth edges; depth noise sigma =
    (noise_floor + quadratic z^2) / sqrt(max(confidence, 0.05)); edge pixels
    are flying pixels (a uniform depth between the 3x3 neighbourhood's nearest
    and farthest surfaces) with probability flying_pixel_probability.
    """
    z = np.asarray(depth_true, np.float32)
    h, w = z.shape
    hit = np.isfinite(z) & (z >= cfg.min_depth_m) & (z <= cfg.max_depth_m)
    far = np.float32(2.0 * cfg.max_depth_m)
    zf = np.where(np.isfinite(z) & (z > 0), z, far).astype(np.float32)
    zf = np.minimum(zf, far)
    # Incidence from the depth normals.
    P = backproject(zf, intr)
    dx = np.zeros_like(P)
    dy = np.zeros_like(P)
    dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dy[1:-1] = P[2:] - P[:-2]
    n = np.cross(dx, dy)
    nn = np.linalg.norm(n, axis=-1) * np.linalg.norm(P, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_inc = np.abs(np.einsum("hwk,hwk->hw", n, P)) / nn
    cos_inc = np.where(np.isfinite(cos_inc), cos_inc, 0.5).astype(np.float32)
    # Depth edges: a jump shows in the second difference, which a smooth
    # (even steep) surface keeps near zero.
    zmin, zmax = _neighbour_range(zf)
    p = np.pad(zf, 1, mode="edge")
    d2h = np.abs(p[1:-1, :-2] + p[1:-1, 2:] - 2 * zf)
    d2v = np.abs(p[:-2, 1:-1] + p[2:, 1:-1] - 2 * zf)
    edge = np.maximum(d2h, d2v) > cfg.edge_threshold_m
    albedo = color_registered.astype(np.float32).mean(axis=-1) / 255.0
    with np.errstate(divide="ignore"):
        amplitude = cfg.amplitude_at_1m * albedo * cos_inc / np.maximum(zf, 1e-3) ** 2
    conf = np.clip(amplitude, 0.0, 1.0).astype(np.float32)
    conf[edge] *= rng.uniform(0.05, 0.5, size=int(edge.sum())).astype(np.float32)
    sigma = (cfg.noise_floor_m + cfg.noise_quadratic_m_per_m2 * zf ** 2) / np.sqrt(
        np.maximum(conf, 0.05))
    z_meas = zf + sigma * rng.standard_normal((h, w), dtype=np.float32)
    fly = edge & (rng.random((h, w)) < cfg.flying_pixel_probability)
    z_meas[fly] = zmin[fly] + rng.random(int(fly.sum()), dtype=np.float32) * (
        zmax[fly] - zmin[fly])
    returned = hit & (conf >= cfg.no_return_confidence) & (z_meas > 0) & (
        z_meas <= cfg.max_depth_m)
    conf[~returned] = 0.0
    color = color_registered.astype(np.float32)
    if cfg.color_noise_std > 0:
        color = color + cfg.color_noise_std * rng.standard_normal(color.shape, dtype=np.float32)
    color_noisy = np.clip(np.rint(color), 0, 255).astype(np.uint8)
    valid = returned & (conf >= cfg.min_confidence)
    cloud = organized_cloud(z_meas, color_noisy, valid, intr, scale)
    depth_m = np.where(returned, z_meas * np.float32(scale[2]), np.nan).astype(np.float32)
    return depth_m, conf, cloud, color_noisy


# --------------------------------------------------------------------------
# Systems
class _FrameSource(LeafSystem):
    """Base: holds a CameraFrame in abstract state, updated at the camera rate.

    Subclasses implement ``_make_frame(context) -> CameraFrame``.
    """

    def __init__(self, *, depth: Intrinsics, color: Intrinsics, rate_hz: float):
        super().__init__()
        self._depth, self._color = depth, color
        self._frame_index = self.DeclareAbstractState(
            AbstractValue.Make(empty_frame(depth, color)))
        period = 1.0 / rate_hz
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        state = {self.abstract_state_ticket(self._frame_index)}
        self.DeclareAbstractOutputPort(
            "color_image", lambda: AbstractValue.Make(ImageRgba8U(color.width, color.height)),
            self._calc_color, prerequisites_of_calc=state)
        self.DeclareAbstractOutputPort(
            "depth_image", lambda: AbstractValue.Make(ImageDepth32F(depth.width, depth.height)),
            self._calc_depth, prerequisites_of_calc=state)
        self.DeclareAbstractOutputPort(
            "confidence_image",
            lambda: AbstractValue.Make(ImageGrey8U(depth.width, depth.height)),
            self._calc_confidence, prerequisites_of_calc=state)
        self.DeclareAbstractOutputPort(
            "point_cloud_C",
            lambda: AbstractValue.Make(np.zeros((depth.height, depth.width, 6), np.float32)),
            self._calc_cloud, prerequisites_of_calc=state)
        self.DeclareStateOutputPort("camera_frame", self._frame_index)

    @property
    def depth_intrinsics(self) -> Intrinsics:
        return self._depth

    @property
    def color_intrinsics(self) -> Intrinsics:
        return self._color

    def _frame(self, context) -> CameraFrame:
        return context.get_abstract_state(self._frame_index).get_value()

    def _update(self, context, state):
        try:
            frame = self._make_frame(context)
        except Exception as e:  # never let a bad frame stop the diagram
            log.error("camera frame at t=%.3f s failed, keeping the last one: %s",
                      context.get_time(), e)
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._frame_index).set_value(frame)
        return EventStatus.Succeeded()

    def _calc_color(self, context, output):
        f = self._frame(context)
        img = output.get_mutable_value()
        a = img.mutable_data
        a[..., :3] = f.color
        a[..., 3] = 255

    def _calc_depth(self, context, output):
        output.get_mutable_value().mutable_data[..., 0] = self._frame(context).depth_m

    def _calc_confidence(self, context, output):
        c = self._frame(context).confidence
        output.get_mutable_value().mutable_data[..., 0] = np.clip(
            np.rint(c * 255), 0, 255).astype(np.uint8)

    def _calc_cloud(self, context, output):
        output.set_value(self._frame(context).point_cloud_C)


class SimToFCamera(_FrameSource):
    """The ToF noise model on rendered images, sampled at the camera rate.

    .. pydrake_system::

        name: SimToFCamera
        input_ports:
        - depth_true
        - color_registered_true
        - color_true
        output_ports:
        - color_image
        - depth_image
        - confidence_image
        - point_cloud_C
        - camera_frame

    Each frame's noise comes from ``np.random.default_rng([random_seed, k])``
    with k the frame number (round(t * rate)), so a frame is reproducible
    from the seed and its time alone.
    """

    def __init__(self, cfg: SimCamera, *, scale=(1.0, 1.0, 1.0), random_seed: int = 0):
        cfg.validate()
        super().__init__(depth=depth_intrinsics(cfg), color=color_intrinsics(cfg),
                         rate_hz=cfg.rate_hz)
        self._cfg, self._scale, self._seed = cfg, np.asarray(scale, float), int(random_seed)
        d, c = self._depth, self._color
        self._depth_port = self.DeclareAbstractInputPort(
            "depth_true", AbstractValue.Make(ImageDepth32F(d.width, d.height)))
        self._creg_port = self.DeclareAbstractInputPort(
            "color_registered_true", AbstractValue.Make(ImageRgba8U(d.width, d.height)))
        self._color_port = self.DeclareAbstractInputPort(
            "color_true", AbstractValue.Make(ImageRgba8U(c.width, c.height)))

    def _make_frame(self, context) -> CameraFrame:
        t = context.get_time()
        k = int(round(t * self._cfg.rate_hz))
        rng = np.random.default_rng([self._seed, k])
        depth = self._depth_port.Eval(context).data[..., 0]
        creg = self._creg_port.Eval(context).data[..., :3]
        color = self._color_port.Eval(context).data[..., :3]
        depth_m, conf, cloud, creg_noisy = tof_measurement(depth, creg, self._depth, self._cfg,
                                                           self._scale, rng)
        if self._cfg.color_noise_std > 0:
            noisy = color.astype(np.float32) + self._cfg.color_noise_std * rng.standard_normal(
                color.shape, dtype=np.float32)
            color = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return CameraFrame(t, np.array(color, np.uint8), creg_noisy, depth_m, conf, cloud)


class ReplayFrames(_FrameSource):
    """Frames from a recording folder, by time stamp (module docstring: the format).

    .. pydrake_system::

        name: ReplayFrames
        output_ports:
        - color_image
        - depth_image
        - confidence_image
        - point_cloud_C
        - camera_frame

    At diagram time t the frame shown is the last one whose time stamp,
    relative to the first frame's, is <= t (modulo the recording's length
    when ``loop``). The recording is read and checked when constructed.
    """

    def __init__(self, cfg: ReplayCamera):
        rec = load_recording(cfg.folder)
        super().__init__(depth=rec.depth_intrinsics, color=rec.color_intrinsics,
                         rate_hz=rec.rate_hz)
        self._rec, self._loop = rec, cfg.loop
        self.scale = rec.scale

    @property
    def recording(self) -> "Recording":
        return self._rec

    def _make_frame(self, context) -> CameraFrame:
        t = context.get_time()
        times = self._rec.times_s - self._rec.times_s[0]
        length = times[-1] + 1.0 / self._rec.rate_hz
        if self._loop and t >= length:
            t = math.fmod(t, length)
        i = int(np.searchsorted(times, t + 1e-9, side="right")) - 1
        f = self._rec.frames[max(i, 0)]
        return CameraFrame(context.get_time(), f.color, f.color_registered, f.depth_m,
                           f.confidence, f.point_cloud_C)


# --------------------------------------------------------------------------
# Recording
def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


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
class Recording:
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
                              f"{sorted(data)}); see shunjun_drake/camera.py for the format")
    for k, (shape, dtype) in expected.items():
        a = data[k]
        if a.shape != shape or not np.issubdtype(a.dtype, dtype):
            raise PerceptionError(f"replay frame {path}: `{k}` has shape {a.shape} dtype "
                                  f"{a.dtype}, meta.json's intrinsics need {shape} "
                                  f"{dtype.__name__}")
    if data["time_s"].shape != () or not np.isfinite(data["time_s"]):
        raise PerceptionError(f"replay frame {path}: `time_s` must be one finite number, got "
                              f"{data['time_s']!r}")
    depth_m = data["depth_m"].astype(np.float32)
    conf = data["confidence"].astype(np.float32)
    if "point_cloud_C" in data:
        cloud = data["point_cloud_C"]
        if cloud.shape != (h, w, 6):
            raise PerceptionError(f"replay frame {path}: `point_cloud_C` has shape "
                                  f"{cloud.shape}, expected {(h, w, 6)}")
        cloud = cloud.astype(np.float32)
    else:
        z_true = depth_m / np.float32(scale[2])
        cloud = organized_cloud(z_true, data["color_registered"], np.isfinite(depth_m), depth,
                                scale)
    return CameraFrame(float(data["time_s"]), data["color"], data["color_registered"], depth_m,
                       conf, cloud)


def load_recording(folder: str | os.PathLike) -> Recording:
    """Read and check a recording folder; PerceptionError names the file and the problem."""
    if not folder:
        raise PerceptionError("ReplayCamera `folder` is empty; set it to a folder written by "
                              "`shunjun perceive record`")
    folder = Path(folder)
    repo = Path(__file__).resolve().parent.parent
    if not folder.is_absolute() and not folder.exists() and (repo / folder).exists():
        folder = repo / folder  # relative to the checkout, as diagrams/replay.yaml is
    meta_path = folder / "meta.json"
    if not folder.is_dir():
        raise PerceptionError(f"replay folder {folder} does not exist; record one with "
                              f"`shunjun perceive record -o {folder}`")
    if not meta_path.is_file():
        raise PerceptionError(f"replay folder {folder} has no meta.json; it is not a recording "
                              f"(record one with `shunjun perceive record`)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        raise PerceptionError(f"{meta_path} is not valid JSON ({e})") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise PerceptionError(f"{meta_path}: `format` must be \"{FORMAT_NAME}\", got "
                              f"{meta.get('format') if isinstance(meta, dict) else meta!r}")
    if meta.get("version") != FORMAT_VERSION:
        raise PerceptionError(f"{meta_path}: `version` {meta.get('version')!r} is not supported "
                              f"(this build reads version {FORMAT_VERSION})")
    depth = Intrinsics.from_dict(meta.get("depth_intrinsics"), f"{meta_path} `depth_intrinsics`")
    color = Intrinsics.from_dict(meta.get("color_intrinsics"), f"{meta_path} `color_intrinsics`")
    try:
        rate = float(meta.get("rate_hz"))
        scale = np.asarray(meta.get("scale", [1, 1, 1]), float).reshape(3)
    except (TypeError, ValueError) as e:
        raise PerceptionError(f"{meta_path}: `rate_hz` must be a number and `scale` 3 numbers "
                              f"({e})") from e
    if not (math.isfinite(rate) and rate > 0):
        raise PerceptionError(f"{meta_path}: `rate_hz` = {rate} must be > 0")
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


# --------------------------------------------------------------------------
# The sim camera's renderer and its scene extras
def _shape(kind: str, size):
    if kind == "box":
        return Box(*size)
    if kind == "sphere":
        return Sphere(size[0])
    return Cylinder(size[0], size[1])


def add_distractors(scene_graph, distractors: list[Distractor], X_WO: RigidTransform) -> list:
    """Register visual-only shapes in the SceneGraph (perception + illustration roles)."""
    if not distractors:
        return []
    source = scene_graph.RegisterSource("shunjun_distractors")
    ids = []
    for d in distractors:
        X_FG = RigidTransform(RollPitchYaw(np.radians(d.rpy_deg)), d.xyz_m)
        X_WG = X_WO @ X_FG if d.frame == "O" else X_FG
        gid = scene_graph.RegisterAnchoredGeometry(
            source, GeometryInstance(X_WG, _shape(d.kind, d.size), d.name))
        perception = PerceptionProperties()
        perception.AddProperty("phong", "diffuse", Rgba(*d.rgba))
        scene_graph.AssignRole(source, gid, perception)
        scene_graph.AssignRole(source, gid, MakePhongIllustrationProperties(d.rgba))
        ids.append(gid)
    return ids


def _render_cameras(cfg: SimCamera):
    d, c = depth_intrinsics(cfg), color_intrinsics(cfg)
    clip = ClippingRange(0.01, 10.0)
    core_d = RenderCameraCore(RENDERER_NAME, d.camera_info(), clip, RigidTransform())
    core_c = RenderCameraCore(RENDERER_NAME, c.camera_info(), clip, RigidTransform())
    depth_cam = DepthRenderCamera(core_d, DepthRange(0.02, 2.0 * cfg.max_depth_m + 0.1))
    return ColorRenderCamera(core_d, False), depth_cam, ColorRenderCamera(core_c, False)


def ensure_renderer(scene_graph) -> None:
    if not scene_graph.HasRenderer(RENDERER_NAME):
        scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(RenderEngineVtkParams()))


class CameraSource(Diagram):
    """The scenario's camera: a SimCamera (rendered + ToF model) or a ReplayCamera.

    .. pydrake_system::

        name: CameraSource
        input_ports:
        - query_object (SimCamera only)
        output_ports:
        - color_image
        - depth_image
        - confidence_image
        - point_cloud_C
        - camera_frame

    Args:
        config: SimCamera or ReplayCamera.
        scene_graph: the SceneGraph to render (SimCamera; gets a VTK renderer).
        X_WC: the camera's optical frame in the world (SimCamera).
        scale: the per-axis scale error of measured points (SimCamera).
        random_seed: seed of the noise (SimCamera).
    """

    def __init__(self, config: SimCamera | ReplayCamera, *, scene_graph=None,
                 X_WC: RigidTransform | None = None, scale=(1.0, 1.0, 1.0),
                 random_seed: int = 0):
        super().__init__()
        builder = DiagramBuilder()
        if isinstance(config, SimCamera):
            if scene_graph is None or X_WC is None:
                raise ConfigError("CameraSource(SimCamera) needs the scene_graph and X_WC")
            ensure_renderer(scene_graph)
            creg_cam, depth_cam, color_cam = _render_cameras(config)
            world = scene_graph.world_frame_id()
            depth_sensor = builder.AddNamedSystem(
                "depth_sensor", RgbdSensor(world, X_WC, creg_cam, depth_cam))
            color_sensor = builder.AddNamedSystem(
                "color_sensor", RgbdSensor(world, X_WC, color_cam, depth_cam))
            tof = builder.AddNamedSystem("tof", SimToFCamera(config, scale=scale,
                                                             random_seed=random_seed))
            builder.ExportInput(depth_sensor.query_object_input_port(), "query_object")
            builder.ConnectInput("query_object", color_sensor.query_object_input_port())
            builder.Connect(depth_sensor.depth_image_32F_output_port(),
                            tof.GetInputPort("depth_true"))
            builder.Connect(depth_sensor.color_image_output_port(),
                            tof.GetInputPort("color_registered_true"))
            builder.Connect(color_sensor.color_image_output_port(),
                            tof.GetInputPort("color_true"))
            source = tof
        elif isinstance(config, ReplayCamera):
            source = builder.AddNamedSystem("replay", ReplayFrames(config))
        else:
            raise ConfigError(f"camera backend {type(config).__name__} has no CameraSource; "
                              f"use !SimCamera or !ReplayCamera")
        for name in ("color_image", "depth_image", "confidence_image", "point_cloud_C",
                     "camera_frame"):
            builder.ExportOutput(source.GetOutputPort(name), name)
        self.depth_intrinsics = source.depth_intrinsics
        self.color_intrinsics = source.color_intrinsics
        self.scale = np.asarray(getattr(source, "scale", scale), float)
        self.rate_hz = float(config.rate_hz) if isinstance(config, SimCamera) else (
            source.recording.rate_hz)
        builder.BuildInto(self)


def add_camera_source(builder, *, scenario, plant, scene_graph, models) -> CameraSource:
    """Add the scenario's CameraSource to the station builder and export its ports.

    Exports ``color_image``, ``depth_image``, ``confidence_image``,
    ``point_cloud_C``, ``camera_frame`` and ``X_WC`` (AbstractValue
    RigidTransform: the simulated camera's true pose, ground truth).
    """
    cfg = scenario.camera
    if isinstance(cfg, NoCamera):
        raise ConfigError("add_camera_source called with !NoCamera")
    if isinstance(cfg, SimCamera):
        cfg.validate("scenario `camera`")
        add_distractors(scene_graph, cfg.distractors, scenario.opponent.X_WO())
    camera = builder.AddNamedSystem("camera", CameraSource(
        cfg, scene_graph=scene_graph, X_WC=models.X_WC, scale=scenario.camera_pose.scale,
        random_seed=scenario.random_seed))
    if isinstance(cfg, SimCamera):
        builder.Connect(scene_graph.get_query_output_port(), camera.GetInputPort("query_object"))
    for name in ("color_image", "depth_image", "confidence_image", "point_cloud_C",
                 "camera_frame"):
        builder.ExportOutput(camera.GetOutputPort(name), name)
    x_wc = builder.AddNamedSystem("camera_X_WC", ConstantValueSource(
        AbstractValue.Make(RigidTransform(models.X_WC))))
    builder.ExportOutput(x_wc.get_output_port(), "X_WC")
    return camera


def make_camera_scene(scenario, *, position_rad=None) -> tuple[Diagram, CameraSource]:
    """A light diagram of the scene and the scenario's camera, without servos.

    The arm is held at ``position_rad`` (servo angles, default the scenario's
    initial posture): gravity is off and nothing drives it, so time can
    advance for several frames. Exports the camera ports as
    :func:`add_camera_source` does. For snapshots, recordings and benchmarks.
    """
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig

    from shunjun_drake.robot import JOINT_NAMES, resolve_robot
    from shunjun_drake.scene.placement import add_scene
    robot = resolve_robot(scenario.true_robot)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
    models = add_scene(plant, robot=robot, camera_pose=scenario.camera_pose,
                       opponent=scenario.opponent, marker=scenario.calibration_marker)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    plant.Finalize()
    q = np.asarray(scenario.initial_position_rad if position_rad is None else position_rad,
                   float) + robot.offsets
    for i, name in enumerate(JOINT_NAMES):
        plant.GetJointByName(name, models.arm).set_default_angle(float(q[i]))
    camera = add_camera_source(builder, scenario=scenario, plant=plant, scene_graph=scene_graph,
                               models=models)
    diagram = builder.Build()
    diagram.set_name("camera_scene")
    return diagram, camera


def ideal_depth(diagram: Diagram, camera: CameraSource, context) -> np.ndarray | None:
    """The rendered, noise-free depth (H, W) [m] of a SimCamera (None for replay)."""
    try:
        sensor = camera.GetSubsystemByName("depth_sensor")
    except RuntimeError:
        return None
    sub = sensor.GetMyContextFromRoot(context)
    return np.array(sensor.depth_image_32F_output_port().Eval(sub).data[..., 0])


# --------------------------------------------------------------------------
# Ground truth of the simulated scene (tests, benchmarks)
def opponent_truth_C(scenario, X_WC: RigidTransform) -> dict[str, np.ndarray]:
    """True centres of the opponent's targets as the camera measures them.

    diag(scale) * p_C: the design's camera model (measured = S * true), so a
    perfect detector reports these; X_WC is the camera's true pose.
    """
    from shunjun_drake import scene
    X_CO = X_WC.inverse() @ scenario.opponent.X_WO()
    scale = np.asarray(scenario.camera_pose.scale, float)
    return {k: scale * (X_CO @ v) for k, v in scene.opponent_target_centres_O().items()}


def visible_target_pixels(depth_true: np.ndarray, valid: np.ndarray, intr: Intrinsics, scenario,
                          X_WC: RigidTransform, tolerance_m: float = 0.004) -> dict[str, int]:
    """Valid pixels whose true surface point lies on each target's surface (visibility)."""
    from shunjun_drake import scene
    z = np.where(np.isfinite(depth_true) & (depth_true > 0), depth_true, np.nan)
    P_C = backproject(z, intr).reshape(-1, 3)
    ok = valid.reshape(-1) & np.isfinite(P_C[:, 2])
    X_OC = scenario.opponent.X_WO().inverse() @ X_WC
    P_O = (X_OC.rotation().matrix() @ P_C[ok].T).T + X_OC.translation()
    counts = {}
    for part in scene.opponent_parts():
        if part.name not in TARGET_KINDS:
            continue
        X_OP = RigidTransform(RollPitchYaw(part.rpy), part.xyz)
        Q = (X_OP.inverse().rotation().matrix() @ P_O.T).T + X_OP.inverse().translation()
        if part.kind == "sphere":
            on = np.abs(np.linalg.norm(Q, axis=1) - part.size[0]) <= tolerance_m
        else:
            r, length = part.size
            rho = np.linalg.norm(Q[:, :2], axis=1)
            on = (rho <= r + tolerance_m) & (np.abs(Q[:, 2]) <= length / 2 + tolerance_m) & (
                (rho >= r - tolerance_m) | (np.abs(Q[:, 2]) >= length / 2 - tolerance_m))
        counts[part.name] = int(on.sum())
    return counts
