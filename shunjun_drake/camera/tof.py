"""The ToF noise model: a rendered, ideal depth image turned into a DS325-like measurement."""

import numpy as np

from shunjun_drake.camera.config import SimCamera
from shunjun_drake.camera.frames import Intrinsics, backproject, organized_cloud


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
