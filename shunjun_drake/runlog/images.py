"""Image codecs of the run log (Pillow): PNG (lossless, 8-bit grey or RGB) and JPEG.

And the inverse of topics.frame_messages: a CameraFrame from its logged images
(:func:`decode_frame`), its cloud rebuilt from the logged z by pinhole
back-projection with the camera's per-axis scale, exactly as the camera
sources build it.
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from shunjun_drake.camera.frames import CameraFrame, Intrinsics
from shunjun_drake.errors import ConfigError


def encode_png(a: np.ndarray) -> bytes:
    """(H, W) or (H, W, 3) uint8 -> PNG bytes (fast zlib level: the chunk is zstd'd anyway)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(a, np.uint8)).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def encode_jpeg(a: np.ndarray, quality: int = 85) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(a, np.uint8)).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def decode_image(data: bytes) -> np.ndarray:
    """PNG or JPEG bytes -> uint8 array (H, W) or (H, W, 3)."""
    with Image.open(io.BytesIO(data)) as img:
        return np.array(img)


def decode_depth(msg) -> np.ndarray:
    """A foxglove.RawImage 32FC1 -> (H, W) float32."""
    if msg.encoding != "32FC1":
        raise ConfigError(f"logged depth has encoding {msg.encoding!r}, not 32FC1")
    return np.frombuffer(msg.data, dtype="<f4").reshape(msg.height, msg.width).copy()


def rebuild_cloud(z: np.ndarray, color_registered: np.ndarray, intr: Intrinsics,
                  scale) -> np.ndarray:
    """(H, W, 6) float32 organized cloud from the logged z (NaN = invalid) and colour.

    The camera sources compute x = (ray_x z_true) s_x and z = z_true s_z in
    float32; this undoes s_z and repeats those products.
    """
    s = np.asarray(scale, np.float32)
    z_true = z.astype(np.float32) / s[2]
    rays = intr.rays()
    xyz = np.stack([rays[..., 0] * z_true, rays[..., 1] * z_true, z_true], axis=-1) * s
    xyz[..., 2] = z                      # the logged z itself, bit for bit
    return np.concatenate([xyz, color_registered.astype(np.float32)], axis=-1)


def decode_frame(time_s: float, images: dict, intr: Intrinsics, color_intr: Intrinsics,
                 scale) -> CameraFrame:
    """A CameraFrame from one frame's messages by topic (topics.FRAME_TOPICS).

    The depth_m of the frame is the cloud's z (returns the confidence gate
    dropped are NaN); the colour camera's image is the logged JPEG.
    """
    z = decode_depth(images["/camera/depth"])
    creg = decode_image(images["/camera/color_registered"].data)
    conf = (decode_image(images["/camera/confidence"].data).astype(np.float32) / 255.0
            if "/camera/confidence" in images else np.isfinite(z).astype(np.float32))
    color = (decode_image(images["/camera/color"].data) if "/camera/color" in images
             else np.zeros((color_intr.height, color_intr.width, 3), np.uint8))
    return CameraFrame(time_s, color, creg, z.copy(), conf,
                       rebuild_cloud(z, creg, intr, scale))
