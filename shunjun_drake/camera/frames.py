"""Camera frames: pinhole intrinsics, the RGB-D frame and its organized point cloud.

A :class:`CameraFrame` holds, on the depth grid (H, W) (240 x 320 on the
DS325-like ToF camera) and the colour grid (Hc, Wc) (480 x 640):

* ``color`` -- (Hc, Wc, 3) uint8, the colour camera;
* ``color_registered`` -- (H, W, 3) uint8, colour registered to the depth grid;
* ``depth_m`` -- (H, W) float32 [m]: the measured z (scale error and noise
  included); NaN where there is no return;
* ``confidence`` -- (H, W) float32 in [0, 1];
* ``point_cloud_C`` -- (H, W, 6) float32, organized like the depth image: x, y,
  z [m] in the optical frame C (x right, y down, z out of the lens), then r, g,
  b in 0..255 from the registered colour; NaN in x, y, z where invalid;
* ``time_s`` -- the time stamp [s].
"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.sensors import CameraInfo

from shunjun_drake.camera.config import SimCamera
from shunjun_drake.config import spec


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics [px]: u = fx x / z + cx, v = fy y / z + cy (pixel centres at integers).

    Bounds (a replay folder's meta.json is checked against them): images up to
    8192 px, focal lengths up to 1e6 px, the principal point within 1e6 px.
    """
    width: int = field(metadata=spec(1, 8192, "px"))
    height: int = field(metadata=spec(1, 8192, "px"))
    fx: float = field(metadata=spec(0, 1e6, "px", lo_open=True))
    fy: float = field(metadata=spec(0, 1e6, "px", lo_open=True))
    cx: float = field(metadata=spec(-1e6, 1e6, "px"))
    cy: float = field(metadata=spec(-1e6, 1e6, "px"))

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
    """One RGB-D frame (the module docstring gives shapes and units)."""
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
