"""Compiled (numba) fits of targets of unknown size: a free-radius sphere, a capped
cylinder and an upright box, each from its start to its checks in one call.

A target's size is estimated, not known (perception/config.py KindConfig): the
sphere's radius, the cylinder's radius and length, the box's half sizes are
fitted with the centre, each pulled toward a prior with its own weight (in
units of one point's squared residual: a light hint settles only what the
points leave free, a heavy one holds a size the camera cannot see). The points
carry nothing about a length beyond what they cover (no surface is seen
there), so a length is held at the visible extent along the axis (a level
target's along its fitted axis, from the fitted near face to the far points),
or, seen end-on (one face), at the prior's, the centre half of it behind the
face. Compiled on first call (``cache=True``), as kernels.py.
"""

import numba
import numpy as np

from shunjun_drake.perception.kernels import (
    _cross,
    _trimmed_rms,
    axis_circle,
    kept_normal_equations,
    perp_basis,
    refine_capped_cylinder,
    solve_small,
    trim_weights,
)

#: The 2nd-98th percentile range of points spread evenly over a length.
RANGE_FRACTION = 0.96


@numba.njit(cache=True)
def robust_range(t):
    """The 2nd and 98th percentiles of t (as fits.robust_range: the same order statistics)."""
    n = t.shape[0]
    k = min(n - 1, max(0, int(0.02 * n)))
    s = np.sort(t)
    return s[k], s[n - 1 - k]


@numba.njit(cache=True)
def fit_sphere_free(P, c0, r0, r_prior, w_prior, r_lo, r_hi, iterations):
    """Centre, radius, centre covariance and trimmed RMS of a sphere of unknown radius.

    Gauss-Newton on |p - c| - r over (c, r) with trimmed weights, the radius
    pulled toward ``r_prior`` with weight ``w_prior`` and kept in [r_lo, r_hi].
    """
    n = P.shape[0]
    c = c0.copy()
    r = r0
    res = np.empty(n)
    J = np.empty((n, 4))
    for it in range(iterations + 1):
        for i in range(n):
            d0, d1, d2 = P[i, 0] - c[0], P[i, 1] - c[1], P[i, 2] - c[2]
            dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            res[i] = dist - r
            s = max(dist, 1e-9)
            J[i, 0], J[i, 1], J[i, 2], J[i, 3] = d0 / s, d1 / s, d2 / s, 1.0
        w = trim_weights(res, 0.0015)
        A, g = kept_normal_equations(J, res, w)
        g[3] -= w_prior * (r - r_prior)
        A[3, 3] += w_prior
        if it == iterations:
            s = 0.0
            sw = 0.0
            for i in range(n):
                s += w[i] * res[i] * res[i]
                sw += w[i]
            rms = np.sqrt(s / max(sw, 1.0))
            cov = max(rms, 1e-4) ** 2 * np.linalg.pinv(A)[:3, :3]
            return c, r, cov, rms
        for j in range(4):
            A[j, j] += 1e-9
        step, _ = solve_small(A, g)
        for j in range(3):
            c[j] += min(max(step[j], -0.02), 0.02)
        # (J holds minus the derivatives, as fit_sphere's: d res / d r = -1)
        r = min(max(r + min(max(step[3], -0.01), 0.01), r_lo), r_hi)
        if step[0] ** 2 + step[1] ** 2 + step[2] ** 2 + step[3] ** 2 < 1e-8:
            iterations = it + 1
    return c, r, np.zeros((3, 3)), np.inf  # not reached


@numba.njit(cache=True)
def min_area_yaw(u, v):
    """Angle [rad] in [0, pi/2) of the smallest-area bounding rectangle of 2-D points (u, v):
    a 2-degree search refined to 0.1 degree."""
    best, best_area = 0.0, np.inf
    lo_t, hi_t, step = 0.0, 0.5 * np.pi, np.pi / 90.0
    for _ in range(3):
        t = lo_t
        while t < hi_t:
            ct, st = np.cos(t), np.sin(t)
            x_lo, x_hi, y_lo, y_hi = np.inf, -np.inf, np.inf, -np.inf
            for i in range(u.shape[0]):
                x = ct * u[i] + st * v[i]
                y = -st * u[i] + ct * v[i]
                x_lo, x_hi = min(x_lo, x), max(x_hi, x)
                y_lo, y_hi = min(y_lo, y), max(y_hi, y)
            area = (x_hi - x_lo + 1e-3) * (y_hi - y_lo + 1e-3)
            if area < best_area:
                best, best_area = t, area
            t += step
        lo_t, hi_t, step = best - step, best + step, step / 5.0
    return best % (0.5 * np.pi)


@numba.njit(cache=True)
def _box_sdf(P, c, R, half, w, J):
    """Signed distance (N,) of points to the box (centre c, axes R's columns, half sizes);
    J (N, 8) gets d/d(c, yaw about the axis w (in the box's axes), half, pitch about
    R[:, 1])."""
    n = P.shape[0]
    res = np.empty(n)
    for i in range(n):
        d0, d1, d2 = P[i, 0] - c[0], P[i, 1] - c[1], P[i, 2] - c[2]
        p0 = d0 * R[0, 0] + d1 * R[1, 0] + d2 * R[2, 0]
        p1 = d0 * R[0, 1] + d1 * R[1, 1] + d2 * R[2, 1]
        p2 = d0 * R[0, 2] + d1 * R[1, 2] + d2 * R[2, 2]
        s0 = 1.0 if p0 >= 0 else -1.0
        s1 = 1.0 if p1 >= 0 else -1.0
        s2 = 1.0 if p2 >= 0 else -1.0
        q0, q1, q2 = abs(p0) - half[0], abs(p1) - half[1], abs(p2) - half[2]
        o0, o1, o2 = max(q0, 0.0), max(q1, 0.0), max(q2, 0.0)
        out = np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
        if out > 0:
            res[i] = out
            g0, g1, g2 = s0 * o0 / out, s1 * o1 / out, s2 * o2 / out
            h0, h1, h2 = -o0 / out, -o1 / out, -o2 / out
        else:
            g0 = g1 = g2 = h0 = h1 = h2 = 0.0
            if q0 >= q1 and q0 >= q2:
                res[i], g0, h0 = q0, s0, -1.0
            elif q1 >= q2:
                res[i], g1, h1 = q1, s1, -1.0
            else:
                res[i], g2, h2 = q2, s2, -1.0
        for j in range(3):
            J[i, j] = -(R[j, 0] * g0 + R[j, 1] * g1 + R[j, 2] * g2)
        # a turn about the unit axis u moves p by p x u (u in the box's axes)
        J[i, 3] = g0 * (p1 * w[2] - p2 * w[1]) + g1 * (p2 * w[0] - p0 * w[2]) + g2 * (
            p0 * w[1] - p1 * w[0])
        J[i, 4], J[i, 5], J[i, 6] = h0, h1, h2
        J[i, 7] = g2 * p0 - g0 * p2
    return res


@numba.njit(cache=True)
def refine_upright_box(P, c, yaw, half, h1, up, prior, w_prior, tie_i, tie_j, w_tie,
                       half_lo, half_hi, iterations, tilt):
    """Levenberg-Marquardt on an upright box's signed distance; (centre, axes R (3, 3),
    half sizes, rms).

    The box's axes: x0 = cos(yaw) h1 + sin(yaw) (up x h1), y = up x x0, and with
    ``tilt`` a pitch p about y (a level box's dip, from an approximate ``up``):
    x = cos(p) x0 - sin(p) up, z = sin(p) x0 + cos(p) up (else x = x0, z = up).
    The half sizes are pulled toward ``prior`` (3,) with weights ``w_prior`` (3,) and
    half[tie_i] toward half[tie_j] with weight ``w_tie`` (a square section:
    what decides a hidden face's distance), kept in [half_lo, half_hi].
    """
    n = P.shape[0]
    h2 = _cross(up, h1)
    c = c.copy()
    half = half.copy()
    m = 8 if tilt else 7
    J = np.empty((n, 8))
    R = np.empty((3, 3))
    pitch = 0.0
    lam = 1e-3
    it = 0
    while True:
        x0 = np.cos(yaw) * h1 + np.sin(yaw) * h2
        ey = _cross(up, x0)
        cp, sp = np.cos(pitch), np.sin(pitch)
        for j in range(3):
            R[j, 0], R[j, 1], R[j, 2] = cp * x0[j] - sp * up[j], ey[j], sp * x0[j] + cp * up[j]
        res = _box_sdf(P, c, R, half, R.T @ up, J)
        if it >= iterations:
            return c, R.copy(), half, _trimmed_rms(res)
        w = trim_weights(res, 0.0015)
        A = np.zeros((m, m))
        g = np.zeros(m)
        for i in range(n):
            if w[i] == 0.0:
                continue
            for j in range(m):
                g[j] -= J[i, j] * res[i]
                for k in range(j, m):  # the upper triangle; A is symmetric
                    A[j, k] += J[i, j] * J[i, k]
        for j in range(m):
            for k in range(j):
                A[j, k] = A[k, j]
        for k in range(3):
            g[4 + k] -= w_prior[k] * (half[k] - prior[k])
            A[4 + k, 4 + k] += w_prior[k]
        if w_tie > 0:
            a, b = 4 + tie_i, 4 + tie_j
            e = half[tie_i] - half[tie_j]
            g[a] -= w_tie * e
            g[b] += w_tie * e
            A[a, a] += w_tie
            A[b, b] += w_tie
            A[a, b] -= w_tie
            A[b, a] -= w_tie
        for j in range(m):
            A[j, j] = A[j, j] * (1.0 + lam) + 1e-9
        x, _solved = solve_small(A, g)
        dp = min(max(x[7], -0.2), 0.2) if tilt else 0.0
        pitch += dp
        step = np.empty(3)
        for j in range(3):
            step[j] = min(max(x[j], -0.02), 0.02)
        c = c + step
        yaw += min(max(x[3], -0.2), 0.2)
        ds = 0.0
        for k in range(3):
            dk = min(max(x[4 + k], -0.02), 0.02)
            half[k] = min(max(half[k] + dk, half_lo[k]), half_hi[k])
            ds += dk * dk
        it += 1
        if step @ step + ds + (x[3] * x[3] + dp * dp) * 1e-2 < 1e-8:
            iterations = it  # evaluate once more at the new values and stop


@numba.njit(cache=True)
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@numba.njit(cache=True)
def _hang_from_top(P, centre, a, length):
    """The centre of an upright target whose bottom is hidden (clipped by the image's
    border, or shorter than the length held), moved along its upward unit axis a to
    half the length below its points' top: the caps show no points there, so the fit
    leaves its position along the axis free (it drifted up to 37 mm up the shipped
    do cut by the image's bottom edge). Points showing most of the length keep their
    middle; a top the camera sees from below keeps the fit's."""
    t_lo, t_hi = robust_range((P - centre) @ a)
    if t_hi - t_lo >= 0.85 * length:
        return centre + 0.5 * (t_lo + t_hi) * a
    if (-(centre + t_hi * a)) @ a <= 0:  # the camera is below the top
        return centre
    return centre + (t_hi - 0.5 * length) * a


@numba.njit(cache=True)
def _along_fitted_axis(P, centre, a, length, face_m, l_min, l_max):
    """(length, centre) of a level or tilted target from its points along the fitted unit
    axis a: from the fitted near end (the face toward the camera, which the fit places
    on its points) to the points' far extent, when that shows more than one face (at
    least ``face_m``) and at least the smallest length ``l_min``; else the fit's own
    (one face seen: the length held, the centre half of it behind the face)."""
    if a @ centre > 0:  # toward the camera, at C's origin
        a = -a
    near = centre + 0.5 * length * a
    far, _ = robust_range((P - near) @ a)
    if -far < max(face_m, l_min):
        return length, centre
    length = min(-far, l_max)
    return length, near - 0.5 * length * a


@numba.njit(cache=True)
def cylinder_fit(P, a0, v, up, axis_up, horizontal, phi_max, r_prior, l_prior, free_size,
                 r_min, r_max, l_min, l_max, w_hint, max_rms, clipped, face_m):
    """A capped cylinder about the axis prior a0 (v: the view direction, unit).

    The start: the size (the circle across the axis for an upright one, else
    the extent across it; the visible extent along it), the centroid pushed
    back by the radius or the circle's axis line, along the axis the middle of
    the extent -- or, when part is hidden, the top cap seen from above or the
    near cap seen along the axis, plus half the length. The fit: kernels'
    refine_capped_cylinder, the radius a hint's weight, the length held (the
    visible extent when the points span at least a radius along the axis, else
    at least the prior's, as when ``clipped`` by the image's border).
    An upright cylinder's centre along its axis is then the extent's middle
    (unless clipped); a tilted or level one's length and centre along the
    *fitted* axis are then measured again (the start's axis is only the prior's:
    along it a dipping kote's extent mixes its length with its section), unless
    the points show no more than one face (an extent under ``face_m``, a
    face's thickness in the depth noise: the near cap seen end-on, the centre
    half the held length behind it) or are clipped.

    Returns (pre-check passed, circle r, circle rms, centre, axis, rms, radius,
    length, elongation: the axial extent over the largest across it).
    """
    n = P.shape[0]
    m = np.zeros(3)
    for i in range(n):
        for j in range(3):
            m[j] += P[i, j]
    m /= n
    push = v - (v @ a0) * a0
    push = push / max(np.sqrt(push @ push), 1e-9)
    c_axis, r_axis, rms_axis = axis_circle(P, a0)
    t = (P - m) @ a0
    t_lo, t_hi = robust_range(t)
    radius, length = r_prior, l_prior
    if free_size:
        e1, e2 = perp_basis(a0)
        lo1, hi1 = robust_range(P @ e1)
        lo2, hi2 = robust_range(P @ e2)
        width = max(hi1 - lo1, hi2 - lo2) / RANGE_FRACTION
        if axis_up and r_min <= r_axis <= r_max:
            radius = r_axis
        else:
            radius = 0.5 * width
        radius = _clip(radius, r_min, r_max)
        length = _clip(t_hi - t_lo, l_min, l_max)
    centre = m.copy()
    a = a0.copy()
    if axis_up and not (0.6 * radius < r_axis < 1.6 * radius and rms_axis <= 1.2 * max_rms):
        return False, r_axis, rms_axis, centre, a, np.inf, radius, length, 0.0
    c0 = m + 0.7 * radius * push
    if 0.6 * radius < r_axis < 1.6 * radius:
        c_ax = c_axis + (radius - r_axis) * push
        if (c_ax - m) @ v > 0:  # behind the surface, as it must be
            c0 = c_ax
    t = (P - c0) @ a0
    t_lo, t_hi = robust_range(t)
    held = l_prior
    spans = free_size and (t_hi - t_lo) >= radius and not clipped
    if spans:
        held = _clip((t_hi - t_lo) / RANGE_FRACTION, l_min, l_max)
    elif free_size:  # at least what shows
        held = _clip(max((t_hi - t_lo) / RANGE_FRACTION, l_prior), l_min, l_max)
    length = held
    if t_hi - t_lo >= 0.85 * length:
        t_c = 0.5 * (t_lo + t_hi)
    elif axis_up and (-(c0 + t_hi * a0)) @ a0 > 0:
        t_c = t_hi - 0.5 * length  # the camera sees the top cap
    elif abs(a0 @ v) >= 0.5:  # seen along its axis (within 60 deg): the near cap
        t_c = t_lo + 0.5 * length if a0 @ v > 0 else t_hi - 0.5 * length
    else:
        t_c = 0.5 * (t_lo + t_hi)
    prior = np.array([r_prior, held])
    w = np.array([w_hint, float(n)])
    size_lo = np.array([0.5 * r_min, 0.5 * l_min])
    size_hi = np.array([1.5 * r_max, 1.5 * l_max])
    centre, a, rms, radius, length = refine_capped_cylinder(
        P, c0 + t_c * a0, a0, radius, length, horizontal, up, a0, phi_max, 4, free_size,
        prior, w, size_lo, size_hi)
    if spans and axis_up:
        mid = c0 + 0.5 * (t_lo + t_hi) * a0
        centre = centre + ((mid - centre) @ a) * a
    if free_size and not axis_up and not clipped:
        length, centre = _along_fitted_axis(P, centre, a, length, face_m, l_min, l_max)
    if axis_up and a @ up < 0:
        a = -a
    if axis_up and not spans:
        centre = _hang_from_top(P, centre, a, length)
    d = P - centre
    t = d @ a
    e1, e2 = perp_basis(a)
    lo_t, hi_t = robust_range(t)
    x1 = d @ e1
    x2 = d @ e2
    across = max(x1.max() - x1.min(), x2.max() - x2.min(), 1e-6)
    return True, r_axis, rms_axis, centre, a, rms, radius, length, (hi_t - lo_t) / across


@numba.njit(cache=True)
def box_fit(P, v, up, axis_up, r_prior, l_prior, r_min, r_max, l_min, l_max, w_hint,
            clipped, face_m):
    """An upright box with a square section across its axis (up, or the horizontal
    nearest the view direction v).

    The start: the yaw of the smallest rectangle holding the points seen from
    above (x within 45 deg of the view), the faces the camera sees at the points'
    near extents, a hidden face one width (the square section) behind, the
    length the visible extent along the axis (or the prior's, for a box seen
    end-on -- its x extent under its half width -- or ``clipped`` by the image's
    border: at least the prior's, an upright one hanging from its top). The
    fit: refine_upright_box, the section tied square, the length held; an
    upright box's centre along its axis is then the extent's middle (unless clipped),
    a level one's length and centre along the fitted x measured again, as
    cylinder_fit's (``face_m``: a face's thickness in the depth noise).

    Returns (centre, axis, rms, half width, length, x direction).
    """
    n = P.shape[0]
    h1 = v - (v @ up) * up
    h1 = h1 / np.sqrt(h1 @ h1)
    h2 = _cross(up, h1)
    m = np.zeros(3)
    for i in range(n):
        for j in range(3):
            m[j] += P[i, j]
    m /= n
    d = P - m
    yaw = min_area_yaw(d @ h1, d @ h2)
    if yaw > np.pi / 4:
        yaw -= np.pi / 2  # x within 45 deg of the view
    ex = np.cos(yaw) * h1 + np.sin(yaw) * h2
    ey = _cross(up, ex)
    R = np.empty((3, 3))
    for j in range(3):
        R[j, 0], R[j, 1], R[j, 2] = ex[j], ey[j], up[j]
    lo = np.empty(3)
    hi = np.empty(3)
    for k in range(3):
        lo[k], hi[k] = robust_range(P @ R[:, k])
    ext = hi - lo
    half = np.empty(3)
    prior = np.empty(3)
    w = np.full(3, w_hint)
    size_lo = np.empty(3)
    size_hi = np.empty(3)
    if axis_up:  # square section in x, y; z the length
        h = _clip(0.5 * max(ext[0], ext[1]) / RANGE_FRACTION, r_min, r_max)
        half[0], half[1] = h, h
        prior[0], prior[1] = r_prior, r_prior
        ti, tj, jl = 0, 1, 2
        spans = not clipped
    else:  # x along the axis (toward us), square section in y, z
        h = _clip(0.5 * max(ext[1], ext[2]) / RANGE_FRACTION, r_min, r_max)
        half[1], half[2] = h, h
        prior[1], prior[2] = r_prior, r_prior
        ti, tj, jl = 1, 2, 0
        spans = ext[0] >= h and not clipped
    for k in range(3):
        size_lo[k], size_hi[k] = 0.5 * r_min, 1.5 * r_max
    size_lo[jl], size_hi[jl] = 0.25 * l_min, 0.75 * l_max
    w[jl] = float(n)  # the length held, as if every point measured it
    if spans:
        half[jl] = _clip(0.5 * ext[jl] / RANGE_FRACTION, 0.5 * l_min, 0.5 * l_max)
    else:  # at least what shows
        half[jl] = _clip(0.5 * max(ext[jl] / RANGE_FRACTION, l_prior), 0.5 * l_min,
                         0.5 * l_max)
    prior[jl] = half[jl]
    c = np.empty(3)  # behind the near faces (x: the front face faces the camera)
    c[0] = lo[0] + half[0]
    if lo[1] > 0:
        c[1] = lo[1] + half[1]
    elif hi[1] < 0:
        c[1] = hi[1] - half[1]
    else:
        c[1] = 0.5 * (lo[1] + hi[1])
    c[2] = 0.5 * (lo[2] + hi[2]) if spans or not axis_up else hi[2] - half[2]
    c_start = R @ c
    centre, R, half, rms = refine_upright_box(P, c_start, yaw, half, h1, up, prior, w,
                                              ti, tj, float(n), size_lo, size_hi, 5,
                                              not axis_up)
    ex = R[:, 0].copy()
    if axis_up:
        if spans:
            centre = centre + ((c_start - centre) @ up) * up
        else:
            centre = _hang_from_top(P, centre, up, 2 * half[2])
        return centre, up.copy(), rms, 0.5 * (half[0] + half[1]), 2 * half[2], ex
    length = 2 * half[0]
    if not clipped:  # the length along the fitted x (cylinder_fit's _along_fitted_axis)
        length, centre = _along_fitted_axis(P, centre, ex, length, face_m, l_min, l_max)
    return centre, ex, rms, 0.5 * (half[1] + half[2]), length, ex
