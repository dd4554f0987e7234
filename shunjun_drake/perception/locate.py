"""Where one candidate region's object is, its shape and size, or why it is no target.

``locate(P, kind, kc, up, fraction)`` is step 6 of the detector's pipeline
(perception/detector.py): a kind is a colour and a family of shapes
(KindConfig.family()), so the region's points are fitted with each of the
kind's shapes, their size estimated (shape_kernels.py; the known size only a
prior), the best fit kept, and shape features reject look-alikes: the extent,
a sphere's roundness and silhouette, a kote's or do's straightness (a ball
that a free sphere fits better is not one), every estimated size within its
range, the fit's RMS and the axis direction. Every rejection is logged at
DEBUG with the failing feature.
"""

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from shunjun_drake.perception import kernels as _kernels
from shunjun_drake.perception import shape_kernels as _shapes
from shunjun_drake.perception.config import KindConfig
from shunjun_drake.perception.fits import fit_sphere, fit_sphere_free, free_sphere_rms, perp_basis

log = logging.getLogger("shunjun_drake.perception.detector")

#: The depth noise a fit's residuals carry [m]: the scale of one point's weight in the priors.
NOISE_M = 0.0015
#: One face seen edge-on spans about 4 depth-noise sigmas (its 2nd-98th percentiles); a
#: kote's points that span 6 along its axis show more than its near face (its length).
FACE_SIGMAS = 6.0


@dataclass
class Target:
    """A detected target in the camera frame C."""
    kind: str                    # men | kote | do | marker
    position_C: np.ndarray       # (3,) centre of the object [m]
    covariance: np.ndarray       # (3, 3) of position_C [m^2]
    point_count: int             # points in the region
    color_fraction: float        # fraction of them in the kind's HSV range
    centroid_C: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # (3,) [m]
    fit_rms_m: float = math.nan  # trimmed RMS residual of the shape fit [m]
    radius_m: float = math.nan   # estimated radius (sphere, cylinder; a box's half width) [m]
    axis_C: np.ndarray | None = None  # (3,) cylinder or box axis
    shape: str = ""              # the fitted shape: sphere | cylinder | box
    length_m: float = math.nan   # estimated length along the axis (cylinder, box) [m]


def locate(P: np.ndarray, kind: str, kc: KindConfig, up: np.ndarray,
           fraction: float, max_fit_points: int = 150, clipped: bool = False,
           noise=(NOISE_M, 0.0)) -> Target | None:
    """The Target of one candidate region's points P (N, 3) in C, or None if a shape gate fails.

    The cheap features first (extent, then the free sphere on every point),
    the iterative fits on at most ``max_fit_points`` points. ``clipped``: the
    region touches the image's border (its visible extent is a lower bound).
    ``noise``: the camera's depth noise (floor [m], quadratic [m/m^2]).
    """
    count = len(P)
    lo, hi, centroid = _kernels.bounds_mean(P)
    extent = float(np.max(hi - lo))
    if extent > kc.max_extent_m:  # the cheapest feature first
        log.debug("%s candidate of %d points rejected: extent %.3f m > %.3f m", kind, count,
                  extent, kc.max_extent_m)
        return None
    # Shape features on every point (one linear solve); the iterative fits
    # need a hundred or two points, not thousands.
    c_free, r_free, rms_free = free_sphere_rms(P)
    if len(P) > max_fit_points:
        P = np.ascontiguousarray(P[::-(-len(P) // max_fit_points)])
    if kc.shape == "sphere":
        t = _locate_sphere(P, kind, kc, up, count, fraction, centroid, c_free, r_free,
                           rms_free, noise)
        if t is not None and kc.max_fit_sigmas > 0:
            sigma = noise[0] + noise[1] * float(t.position_C @ t.position_C)
            if t.fit_rms_m > kc.max_fit_sigmas * sigma:
                log.debug("%s candidate rejected: fit rms %.4f m is %.2f times the depth "
                          "noise", kind, t.fit_rms_m, t.fit_rms_m / sigma)
                return None
        return t
    m = P.mean(axis=0)
    v = m / np.linalg.norm(m)
    face_m = FACE_SIGMAS * (noise[0] + noise[1] * float(m @ m))
    fits = []
    family = kc.family()
    up_box = up  # a tilted kind's box stands square to its cylinder's axis
    if "cylinder" in family or (kc.max_tilt_deg > 0 and "box" in family):
        fit = _cylinder(P, kind, kc, up, v, clipped, face_m)
        if fit is not None and kc.max_tilt_deg > 0:
            up_box = up - (up @ fit[3]) * fit[3]
            up_box = up_box / np.linalg.norm(up_box)
        if fit is not None and "cylinder" in family:
            fits.append(fit)
            if _snaps(fit, kc):
                # the known size fits: locate it as known (the prior's own opponent)
                known = _cylinder(P, kind, kc, up, v, clipped, face_m, known=True)
                if known is not None and known[2] <= kc.max_fit_rms_m:
                    fits = [known]
                    family = ()  # a good fit of the known shape: no box needed
    if "box" in family:
        fit = _box(P, kind, kc, up, v, clipped, up_box, face_m)
        if fit is not None:
            fits.append(fit)
    if not fits:
        return None
    shape, c, rms, axis, radius, length, elongation = min(fits, key=lambda f: f[2])
    if rms > kc.max_fit_rms_m:
        log.debug("%s candidate rejected: %s fit rms %.4f m", kind, shape, rms)
        return None
    if (kc.round_ratio > 0 and rms_free < kc.round_ratio * rms
            and r_free < 1.5 * max(kc.radius_max_m, kc.radius_m)):
        log.debug("%s candidate rejected: round (a %.3f m sphere fits it within %.4f m, "
                  "the %s within %.4f m)", kind, r_free, rms_free, shape, rms)
        return None
    if elongation < kc.min_elongation:
        log.debug("%s candidate rejected: elongation %.2f < %.2f", kind, elongation,
                  kc.min_elongation)
        return None
    return Target(kind, c, _covariance(P, axis, rms, length), count, fraction, centroid, rms,
                  radius, axis, shape, length)


def _locate_sphere(P, kind, kc, up, count, fraction, centroid, c_free, r_free, rms_free,
                   noise=(NOISE_M, 0.0)):
    """A sphere target: the free-radius gates (round, sized, whole), then the Gauss-Newton fit
    (the radius fitted too with ``free_size``)."""
    if kc.free_size:
        ok = 0.7 * kc.radius_min_m <= r_free <= 1.3 * kc.radius_max_m
    else:
        ok = abs(r_free - kc.radius_m) <= kc.radius_tolerance * kc.radius_m
    if not ok:
        log.debug("%s candidate rejected: free radius %.4f m (%.4f m known, %.4f-%.4f m "
                  "estimated)", kind, r_free, kc.radius_m, kc.radius_min_m, kc.radius_max_m)
        return None
    if rms_free > kc.max_free_rms_m:
        log.debug("%s candidate rejected: not round (free sphere rms %.4f m)", kind, rms_free)
        return None
    if kc.free_size:
        # A ball shows its whole silhouette (a flat patch fits a big sphere too).
        e1, e2 = perp_basis(c_free / max(float(np.linalg.norm(c_free)), 1e-9))
        width = max(np.ptp(P @ e1), np.ptp(P @ e2))
        if width < 1.2 * r_free:
            log.debug("%s candidate rejected: %.3f m wide, too narrow for a %.4f m ball", kind,
                      width, r_free)
            return None
        c, r, cov, rms = fit_sphere_free(
            P, c_free, min(max(r_free, kc.radius_min_m), kc.radius_max_m), prior=kc.radius_m,
            prior_weight=prior_weight(kc), lo=0.5 * kc.radius_min_m, hi=1.5 * kc.radius_max_m)
        if not kc.radius_min_m <= r <= kc.radius_max_m:
            log.debug("%s candidate rejected: radius %.4f m outside %.4f-%.4f m", kind, r,
                      kc.radius_min_m, kc.radius_max_m)
            return None
        if width < 1.2 * r:
            log.debug("%s candidate rejected: %.3f m wide, too narrow for a %.4f m ball", kind,
                      width, r)
            return None
        if abs(r - kc.radius_m) <= kc.snap_m:  # the known size fits: locate it as known
            c, cov, rms = fit_sphere(P, kc.radius_m, start=c + (kc.radius_m - r) * (
                c / max(float(np.linalg.norm(c)), 1e-9)))
    else:
        # The free fit's centre, moved along the view ray by the radius
        # difference, starts the known-radius fit next to its answer.
        dirn = c_free / max(float(np.linalg.norm(c_free)), 1e-9)
        c, cov, rms = fit_sphere(P, kc.radius_m, start=c_free + (kc.radius_m - r_free) * dirn)
        r = r_free
    if rms > kc.max_fit_rms_m:
        log.debug("%s candidate rejected: sphere fit rms %.4f m", kind, rms)
        return None
    # (a fit within the depth noise needs no look-alike check: a box's sphere fit is
    # well above it)
    for shape in kc.not_shapes if rms > noise[0] + noise[1] * float(c @ c) else ():
        other = _look_alike_rms(P, shape, r, up)
        if other * kc.not_ratio < rms:
            log.debug("%s candidate rejected: a %s fits it within %.4f m, the sphere within "
                      "%.4f m", kind, shape, other, rms)
            return None
    return Target(kind, c, cov, count, fraction, centroid, rms, r, None, "sphere")


#: The sizes a look-alike's fit may take [m]: radius or half width, length.
_LOOK_ALIKE_SIZES = (0.005, 0.15, 0.01, 0.3)


def _look_alike_rms(P, shape: str, radius: float, up: np.ndarray) -> float:
    """The trimmed RMS [m] of an upright box or cylinder of free size fitted to P."""
    m = P.mean(axis=0)
    v = m / np.linalg.norm(m)
    r_lo, r_hi, l_lo, l_hi = _LOOK_ALIKE_SIZES
    if shape == "box":
        return float(_shapes.box_fit(P, v, up, True, radius, 2 * radius, r_lo, r_hi, l_lo, l_hi,
                                     0.0, False, 0.0)[2])
    return float(_shapes.cylinder_fit(P, up, v, up, True, False, 0.5, radius, 2 * radius, True,
                                      r_lo, r_hi, l_lo, l_hi, 0.0, np.inf, False, 0.0)[5])


def _snaps(fit, kc: KindConfig) -> bool:
    """Whether a cylinder fit's estimated size agrees with the kind's known one (within
    snap_m in radius, 3 snap_m in length; a horizontal kind's far end may hide behind
    its tsuba, so its visible length may fall short by up to 30 %)."""
    radius, length = fit[4], fit[5]
    dl = length - kc.length_m
    short = 0.3 * kc.length_m if kc.axis == "horizontal" else 3 * kc.snap_m
    return (kc.free_size and kc.shape == "cylinder" and abs(radius - kc.radius_m) <= kc.snap_m
            and -short <= dl <= 3 * kc.snap_m)


def prior_weight(kc: KindConfig) -> float:
    """The size prior's weight in units of one point's squared residual: a hint, as one
    point measuring the size to ``size_sigma_m``."""
    return (NOISE_M / kc.size_sigma_m) ** 2


def _covariance(P, a, rms, length):
    """A heuristic covariance: across the axis 2 rms / sqrt(n) (rms at least 1 mm);
    along it max(15 % of the length, rms) / sqrt(n / 10), as the axial position
    rests on the few cap and end points."""
    e1, e2 = perp_basis(a)
    n = max(len(P), 1)
    sigma_ax = max(length * 0.15, rms)
    return (max(rms, 1e-3) ** 2 * 4.0 / n) * (np.outer(e1, e1) + np.outer(e2, e2)) + (
        sigma_ax ** 2 / max(1.0, n / 10.0)) * np.outer(a, a)


def _axis_prior(P, kc: KindConfig, up: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The kind's axis prior: the world vertical, the horizontal view direction, or free
    (the points' principal direction)."""
    if kc.axis == "up":
        return up
    if kc.axis == "free":
        return np.linalg.eigh(np.cov((P - P.mean(axis=0)).T))[1][:, 2]
    a0 = v - (v @ up) * up
    return a0 / np.linalg.norm(a0)


def _level_enough(a, a0, up, kc: KindConfig, kind: str) -> bool:
    """A horizontal kind's axis a: turned at most max_axis_angle_deg from the prior a0
    about the vertical, dipping at most max_tilt_deg (+ 5 deg) from the level."""
    tilt = math.degrees(math.asin(min(1.0, abs(float(a @ up)))))
    h = a - (a @ up) * up
    turn = math.degrees(math.acos(min(1.0, abs(float(h @ a0)) / max(np.linalg.norm(h), 1e-9))))
    if turn > kc.max_axis_angle_deg or tilt > kc.max_tilt_deg + 5.0:
        log.debug("%s candidate rejected: axis turned %.0f deg, tilted %.0f deg", kind, turn,
                  tilt)
        return False
    return True


def _sizes(kc: KindConfig, free: bool = True):
    """(radius prior, length prior, radius lo, hi, length lo, hi) of the kind [m]."""
    if not (kc.free_size and free):
        return kc.radius_m, kc.length_m, kc.radius_m, kc.radius_m, kc.length_m, kc.length_m
    return (kc.radius_m, kc.length_m, kc.radius_min_m, kc.radius_max_m, kc.length_min_m,
            kc.length_max_m)


def _cylinder(P, kind, kc: KindConfig, up: np.ndarray, v: np.ndarray, clipped: bool,
              face_m: float, known: bool = False):
    """(shape, centre, rms, axis, radius, length, elongation) of the cylinder fit
    (shape_kernels.cylinder_fit; ``known``: of the kind's known size; ``face_m``: the
    extent along the axis one face shows, FACE_SIGMAS), or None when it leaves the
    vertical or the size ranges."""
    a0 = _axis_prior(P, kc, up, v)
    free = kc.free_size and not known
    r0, l0, r_lo, r_hi, l_lo, l_hi = _sizes(kc, free)
    ok, r_axis, rms_axis, centre, a, rms, radius, length, elongation = _shapes.cylinder_fit(
        P, a0, v, up, kc.axis == "up", kc.axis == "horizontal" and kc.max_tilt_deg == 0,
        math.radians(kc.max_axis_angle_deg), r0, l0, free, r_lo, r_hi, l_lo, l_hi,
        prior_weight(kc), kc.max_fit_rms_m, clipped, face_m)
    if not ok:  # the cheap pre-check (loose: it only screens out round look-alikes)
        log.debug("%s candidate rejected: not a cylinder about the vertical (circle r "
                  "%.4f m, rms %.4f m)", kind, r_axis, rms_axis)
        return None
    if kc.axis == "up" and abs(a @ up) < math.cos(math.radians(kc.max_axis_angle_deg)):
        log.debug("%s candidate rejected: axis %.0f deg from vertical", kind,
                  math.degrees(math.acos(min(1.0, abs(a @ up)))))
        return None
    if kc.axis == "horizontal" and not _level_enough(a, a0, up, kc, kind):
        return None
    if free and not (r_lo <= radius <= r_hi and l_lo <= length <= l_hi):
        log.debug("%s candidate rejected: cylinder r %.4f m, length %.4f m outside the "
                  "ranges", kind, radius, length)
        return None
    return "cylinder", centre, rms, a, radius, length, elongation


def _box(P, kind, kc: KindConfig, up: np.ndarray, v: np.ndarray, clipped: bool,
         up_box: np.ndarray, face_m: float):
    """(shape, centre, rms, axis, half width, length, elongation) of the upright box fit
    (shape_kernels.box_fit: a square section across the axis, which is up or the
    horizontal nearest the view; a tilted kind's box stands on ``up_box``, square to its
    cylinder's axis), or None when it leaves the axis cone or the ranges."""
    r0, l0, r_lo, r_hi, l_lo, l_hi = _sizes(kc, True)
    centre, axis, rms, radius, length, ex = _shapes.box_fit(
        P, v, up_box, kc.axis == "up", r0, l0, r_lo, r_hi, l_lo, l_hi, prior_weight(kc),
        clipped, face_m)
    if kc.axis != "up" and not _level_enough(ex, _axis_prior(P, kc, up, v), up, kc, kind):
        return None
    if not (r_lo <= radius <= r_hi and l_lo <= length <= l_hi):
        log.debug("%s candidate rejected: box half width %.4f m, length %.4f m outside the "
                  "ranges", kind, radius, length)
        return None
    return "box", centre, rms, axis, radius, length, length / max(2 * radius, 1e-6)
