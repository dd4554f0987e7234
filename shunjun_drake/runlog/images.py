"""Images of the run log: JPEG (Pillow) for the colour camera, raw 8-bit images, float depth.

And the depth that rebuilds a camera's cloud bit for bit (:func:`measured_z`),
and the inverse of topics.frame_messages (:func:`decode_frame`).
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from shunjun_drake.camera.frames import CameraFrame, Intrinsics, organized_cloud
from shunjun_drake.errors import ConfigError


def encode_jpeg(a: np.ndarray, quality: int = 85) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(a, np.uint8)).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def decode_image(data: bytes) -> np.ndarray:
    """PNG or JPEG bytes -> uint8 array (H, W) or (H, W, 3)."""
    with Image.open(io.BytesIO(data)) as img:
        return np.array(img)


def decode_raw(msg) -> np.ndarray:
    """A foxglove.RawImage rgb8 or mono8 -> uint8 (H, W, 3) or (H, W); a CompressedImage
    (PNG, JPEG) too."""
    if hasattr(msg, "format"):
        return decode_image(msg.data)
    channels = {"rgb8": 3, "mono8": 1}.get(msg.encoding)
    if channels is None:
        raise ConfigError(f"logged image has encoding {msg.encoding!r}, not rgb8 or mono8")
    a = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, channels)
    return a[..., 0].copy() if channels == 1 else a.copy()


def decode_depth(msg) -> np.ndarray:
    """A foxglove.RawImage 32FC1 -> (H, W) float32."""
    if msg.encoding != "32FC1":
        raise ConfigError(f"logged depth has encoding {msg.encoding!r}, not 32FC1")
    return np.frombuffer(msg.data, dtype="<f4").reshape(msg.height, msg.width).copy()


def measured_z(cloud: np.ndarray, intr: Intrinsics, scale) -> np.ndarray | None:
    """The (H, W) float32 z from which ``organized_cloud`` rebuilds `cloud`'s x, y, z bit
    for bit (NaN where invalid), or None when no such z exists (a cloud not made by
    pinhole back-projection with these intrinsics and scale).

    The camera sources compute x = (ray_x z) s_x, y = (ray_y z) s_y and z s_z in float32
    from the measured z; z_cloud / s_z is that z but for the last bit of a few pixels in a
    thousand, which the neighbours one and two steps away fix.
    """
    s = np.asarray(scale, np.float32)
    xyz = cloud[..., :3]
    valid = np.isfinite(xyz).all(axis=-1)
    z = np.where(valid, xyz[..., 2] / s[2], np.nan).astype(np.float32)
    rays = intr.rays()

    def exact(zc, at):
        got = np.stack([rays[..., 0][at] * zc, rays[..., 1][at] * zc, zc], axis=-1) * s
        return np.all(got == xyz[at], axis=-1)
    ok = ~valid
    ok[valid] = exact(z[valid], valid)
    for steps in (1, -1, 2, -2):
        wrong = ~ok
        if not wrong.any():
            break
        cand = z[wrong]
        for _ in range(abs(steps)):
            cand = np.nextafter(cand, np.float32(np.inf if steps > 0 else -np.inf))
        good = exact(cand, wrong)
        rows, cols = np.nonzero(wrong)
        z[rows[good], cols[good]] = cand[good]
        ok[rows[good], cols[good]] = True
    return z if ok.all() else None


def decode_frame(time_s: float, images: dict, intr: Intrinsics, color_intr: Intrinsics,
                 scale) -> CameraFrame:
    """A CameraFrame from one frame's messages by topic (topics.FRAME_TOPICS).

    The cloud is ``organized_cloud`` of the logged measured z (the same float32
    operations as the camera's, so the same bits), or the logged /camera/cloud when the
    frame had to be logged whole. depth_m is the cloud's z (points the confidence gate
    dropped are NaN); the colour camera's image is the logged JPEG.
    """
    z = decode_depth(images["/camera/depth"])
    creg = decode_raw(images["/camera/color_registered"])
    if "/camera/cloud" in images:
        m = images["/camera/cloud"]
        xyz = np.frombuffer(m.data, dtype="<f4").reshape(m.height, m.width, 3)
        cloud = np.concatenate([xyz, creg.astype(np.float32)], axis=-1)
    else:
        cloud = organized_cloud(z, creg, np.isfinite(z), intr, scale)
    conf = (decode_raw(images["/camera/confidence"]).astype(np.float32) / 255.0
            if "/camera/confidence" in images else np.isfinite(z).astype(np.float32))
    color = (decode_image(images["/camera/color"].data) if "/camera/color" in images
             else np.zeros((color_intr.height, color_intr.width, 3), np.uint8))
    return CameraFrame(time_s, color, creg, cloud[..., 2].copy(), conf, cloud)
