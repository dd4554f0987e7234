"""Shape fits of a target's points: known-size sphere and capped cylinder, free sphere, axis circle.

Gauss-Newton and Levenberg-Marquardt loops and linear solves, compiled in
perception/kernels.py. The sphere and cylinder fits and their RMS are
trimmed: residuals beyond 2.5 robust sigmas get no weight
(kernels.trim_weights), so stray edge pixels do not pull a fit. Points are
(N, 3) in C [m]; C's origin is the camera.
"""

import math

import numpy as np

from shunjun_drake.perception import kernels as _kernels
from shunjun_drake.perception import shape_kernels as _shape_kernels


def fit_sphere(P: np.ndarray, radius: float, iterations: int = 6, start=None
               ) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre (3,), its covariance (3, 3) and trimmed RMS [m] of a sphere of known radius.

    Gauss-Newton on |p - c| - r with trimmed weights, from ``start`` or else
    the centroid pushed 0.7 radius away from the camera (the visible cap faces
    the camera at the origin of C); compiled (kernels.fit_sphere).
    """
    P = np.ascontiguousarray(P, float)
    m = P.mean(axis=0)
    c = m + radius * 0.7 * m / max(math.sqrt(m @ m), 1e-9) if start is None else start
    c, cov, rms = _kernels.fit_sphere(P, float(radius), int(iterations),
                                      np.asarray(c, float).copy())
    return c, cov, float(rms)


def free_sphere_rms(P: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Centre, radius (NaN if none) and trimmed RMS [m] of the free (algebraic) sphere fit.

    One linear solve, |q|^2 = 2 c.q + k, on the points taken about their mean
    (which keeps the normal equations well conditioned); the roundness check.
    """
    c, r, rms = _kernels.free_sphere_rms(np.ascontiguousarray(P, float))
    return c, float(r), float(rms)


def _cross(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross is slow for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors that make a right-handed orthonormal basis with the unit vector a."""
    t = (1.0, 0.0, 0.0) if abs(a[0]) < 0.9 else (0.0, 1.0, 0.0)
    e1 = _cross(a, t)
    e1 /= math.sqrt(e1 @ e1)
    return e1, _cross(a, e1)


def refine_capped_cylinder(P: np.ndarray, c: np.ndarray, a: np.ndarray, radius: float,
                           length: float, *, mode: str, up: np.ndarray, a0: np.ndarray,
                           max_turn_deg: float, iterations: int = 4):
    """Levenberg-Marquardt on the capped cylinder's signed distance (known size).

    Fits the centre itself (not just the axis line): points on a visible cap
    fix it along the axis, the lateral surface across it. ``mode``: "up" and
    "free" let the axis turn both ways; "horizontal" only about ``up``, at
    most ``max_turn_deg`` from ``a0``. Along directions the points leave
    free, the damping keeps the starting value. Returns (centre, axis, rms).
    (shape_kernels.cylinder_fit fits the size too.)
    """
    c, a, rms, _, _ = _kernels.refine_capped_cylinder(
        np.ascontiguousarray(P, float), np.asarray(c, float), np.asarray(a, float),
        float(radius), float(length), mode == "horizontal", np.asarray(up, float),
        np.asarray(a0, float), math.radians(max_turn_deg), int(iterations), False,
        np.zeros(2), np.zeros(2), np.zeros(2), np.full(2, np.inf))
    return c, a, float(rms)


def fit_sphere_free(P: np.ndarray, start: np.ndarray, radius: float, *, prior: float,
                    prior_weight: float, lo: float, hi: float, iterations: int = 6):
    """Centre (3,), radius, centre covariance (3, 3) and trimmed RMS of a sphere of unknown
    radius (Gauss-Newton from ``start`` and ``radius``; the radius pulled toward ``prior``
    with ``prior_weight`` -- one point's squared residual weighs 1 -- and kept in [lo, hi])."""
    c, r, cov, rms = _shape_kernels.fit_sphere_free(
        np.ascontiguousarray(P, float), np.asarray(start, float).copy(), float(radius),
        float(prior), float(prior_weight), float(lo), float(hi), int(iterations))
    return c, float(r), cov, float(rms)


def axis_circle(P: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Algebraic circle fit of the points projected along the unit axis a.

    Returns a point on the fitted axis line (3,), the radius and the RMS [m].
    A cylinder about a collapses onto one circle of its radius; a ball gives
    a smaller circle with a large RMS (its parallels have different radii).
    """
    c, r, rms = _kernels.axis_circle(np.ascontiguousarray(P, float), np.asarray(a, float))
    return c, float(r), float(rms)


def robust_range(t: np.ndarray) -> tuple[float, float]:
    """The 2nd and 98th percentiles (by partition, cheaper than np.percentile)."""
    n = len(t)
    k = min(n - 1, max(0, int(0.02 * n)))
    part = np.partition(t, (k, n - 1 - k))
    return float(part[k]), float(part[n - 1 - k])
