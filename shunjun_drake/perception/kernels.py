"""Compiled (numba) loops of perception: crop and colour class, self-removal, region growing, fits.

Plain loops over pixels or points. The crop, self-removal and region-growing
kernels compute exactly what whole-array numpy versions compute (same float32
tests, same order of operations; tests/test_perception_kernels.py keeps those
versions as oracles). The kernels are compiled on first call (``cache=True``
keeps the machine code in ``__pycache__``, so later processes load it in a
fraction of a second); time perception only after one warm-up call.
"""

import numba
import numpy as np

_FLT_MAX = np.float32(np.finfo(np.float32).max)


@numba.njit(cache=True)
def crop_classify(flat, zmax, min2, max2, use_box, box_lo, box_hi, lut, gate):
    """Kept flat pixel indices (N,) int64 and their classes (N,) int8.

    ``flat`` (H*W, 6) float32; a pixel is kept when z <= zmax, its squared
    distance (float32) lies in [min2, max2], it is inside the box (when
    ``use_box``), and -- with ``gate`` -- its colour class is not 0. The
    class: the 64^3 ``lut`` at the colour clipped to 0..255, truncated to an
    integer and shifted right by 2 (NaN counts as 0).
    """
    n = flat.shape[0]
    idx = np.empty(n, np.int64)
    cls = np.empty(n, np.int8)
    k = 0
    for i in range(n):
        z = flat[i, 2]
        if not z <= zmax:
            continue
        x = flat[i, 0]
        y = flat[i, 1]
        d2 = x * x + y * y + z * z
        if not (d2 >= min2 and d2 <= max2):
            continue
        if use_box:
            if not (x >= box_lo[0] and y >= box_lo[1] and z >= box_lo[2]
                    and x <= box_hi[0] and y <= box_hi[1] and z <= box_hi[2]):
                continue
        cell = 0
        for j in range(3):
            v = flat[i, 3 + j]
            q = 0
            if v >= 255.0:
                q = 255
            elif v > 0.0:
                q = int(v)
            cell = (cell << 6) | (q >> 2)
        c = lut[cell]
        if gate and c == 0:
            continue
        idx[k] = i
        cls[k] = c
        k += 1
    return idx[:k], cls[:k]


@numba.njit(cache=True)
def capsule_mask(xyz, seg, radii):
    """(N,) bool: points (N, 3) inside any capsule (segments (K, 2, 3), radii (K,))."""
    n = xyz.shape[0]
    inside = np.zeros(n, np.bool_)
    for s in range(seg.shape[0]):
        ax, ay, az = seg[s, 0, 0], seg[s, 0, 1], seg[s, 0, 2]
        bx, by, bz = seg[s, 1, 0] - ax, seg[s, 1, 1] - ay, seg[s, 1, 2] - az
        ab2 = max(bx * bx + by * by + bz * bz, 1e-12)
        r = radii[s]
        r2 = r * r
        lox, hix = min(ax, ax + bx) - r, max(ax, ax + bx) + r
        loy, hiy = min(ay, ay + by) - r, max(ay, ay + by) + r
        loz, hiz = min(az, az + bz) - r, max(az, az + bz) + r
        for i in range(n):
            if inside[i]:
                continue
            px, py, pz = float(xyz[i, 0]), float(xyz[i, 1]), float(xyz[i, 2])
            if px < lox or px > hix or py < loy or py > hiy or pz < loz or pz > hiz:
                continue
            dx, dy, dz = px - ax, py - ay, pz - az
            t = (dx * bx + dy * by + dz * bz) / ab2
            t = min(max(t, 0.0), 1.0)
            dx -= t * bx
            dy -= t * by
            dz -= t * bz
            if dx * dx + dy * dy + dz * dz <= r2:
                inside[i] = True
    return inside


@numba.njit(cache=True)
def _find(parent, i):
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:  # path compression
        nxt = parent[i]
        parent[i] = root
        i = nxt
    return root


@numba.njit(cache=True)
def _union(parent, i, j):
    a = _find(parent, i)
    b = _find(parent, j)
    if a != b:
        if a < b:
            parent[b] = a
        else:
            parent[a] = b


@numba.njit(cache=True)
def grow(pixels, pts, key, height, width, d_thr2, c_thr2, region_thr2, min_size, max_size):
    """Region labels (N,) in [0, n) or -1, and n (see segmentation.grow_regions).

    ``pixels`` (N,) ascending flat indices in an image ``height`` x ``width``;
    ``pts`` (N, 6) float32; ``key`` (N,) int: neighbours join only with equal
    keys. Pair tests (8-connectivity, each pair once, as the numpy grid
    version): near when the float32 sum of squared coordinate differences is
    <= ``d_thr2``; joined when near and the colour one (NaN colours read 0,
    inf the largest float32) is <= ``c_thr2``. Components of the joined pairs
    (union-find) are the first regions; near pairs that failed only the
    colour test merge their regions when the regions' mean colours (float64,
    summed in pixel order) are within ``region_thr2`` (squared); regions
    outside [min_size, max_size] get -1. Labels are numbered as the
    ndimage + csgraph version numbers them: by the first pixel, in raster
    order, of the region's pixels with no failed pair, else of all of them.
    """
    n = pixels.shape[0]
    labels = np.full(n, -1, np.int64)
    if n == 0:
        return labels, 0
    where = np.full(height * width, -1, np.int64)
    for k in range(n):
        where[pixels[k]] = k
    col = np.empty((n, 3), np.float32)
    for k in range(n):
        for j in range(3):
            v = pts[k, 3 + j]
            if v != v:
                v = np.float32(0.0)
            elif v > _FLT_MAX:
                v = _FLT_MAX
            elif v < -_FLT_MAX:
                v = -_FLT_MAX
            col[k, j] = v
    parent = np.arange(n)
    bad = np.zeros(n, np.bool_)
    cross_a = np.empty(4 * n, np.int64)
    cross_b = np.empty(4 * n, np.int64)
    n_cross = 0
    for k in range(n):
        p = pixels[k]
        r = p // width
        c = p - r * width
        for nb in range(4):
            if nb == 0:
                r2, c2 = r, c + 1
            elif nb == 1:
                r2, c2 = r + 1, c
            elif nb == 2:
                r2, c2 = r + 1, c + 1
            else:
                r2, c2 = r + 1, c - 1
            if r2 >= height or c2 < 0 or c2 >= width:
                continue
            m = where[r2 * width + c2]
            if m < 0:
                continue
            join = False
            if key[k] == key[m]:
                d0 = pts[k, 0] - pts[m, 0]
                d1 = pts[k, 1] - pts[m, 1]
                d2 = pts[k, 2] - pts[m, 2]
                if d0 * d0 + d1 * d1 + d2 * d2 <= d_thr2:
                    e0 = col[k, 0] - col[m, 0]
                    e1 = col[k, 1] - col[m, 1]
                    e2 = col[k, 2] - col[m, 2]
                    if e0 * e0 + e1 * e1 + e2 * e2 <= c_thr2:
                        join = True
                        _union(parent, k, m)
                    else:
                        cross_a[n_cross] = k
                        cross_b[n_cross] = m
                        n_cross += 1
            if not join:
                bad[k] = True
                bad[m] = True
    root = np.empty(n, np.int64)
    for k in range(n):
        root[k] = _find(parent, k)
    # Merge adjacent regions of similar mean colour (the first regions' means).
    if n_cross:
        count = np.zeros(n, np.int64)
        sums = np.zeros((n, 3))
        for k in range(n):
            rt = root[k]
            count[rt] += 1
            for j in range(3):
                sums[rt, j] += np.float64(col[k, j])
        parent2 = np.arange(n)
        for i in range(n_cross):
            a = root[cross_a[i]]
            b = root[cross_b[i]]
            if a == b:
                continue
            s = 0.0
            for j in range(3):
                dm = sums[a, j] / count[a] - sums[b, j] / count[b]
                s += dm * dm
            if s <= region_thr2:
                _union(parent2, a, b)
        for k in range(n):
            root[k] = _find(parent2, root[k])
    size = np.zeros(n, np.int64)
    first = np.full(n, 2 * n, np.int64)  # order key: (has a failed pair, point index)
    for k in range(n):
        rt = root[k]
        size[rt] += 1
        o = k + n if bad[k] else k
        if o < first[rt]:
            first[rt] = o
    roots = np.empty(n, np.int64)
    firsts = np.empty(n, np.int64)
    n_keep = 0
    for k in range(n):
        if root[k] == k and min_size <= size[k] <= max_size:
            roots[n_keep] = k
            firsts[n_keep] = first[k]
            n_keep += 1
    order = np.argsort(firsts[:n_keep])
    new = np.full(n, -1, np.int64)
    for i in range(n_keep):
        new[roots[order[i]]] = i
    for k in range(n):
        labels[k] = new[root[k]]
    return labels, n_keep


# --------------------------------------------------------------------------
# Shape fits (the Gauss-Newton / Levenberg-Marquardt loops of fits.py)
@numba.njit(cache=True)
def solve_small(A, b):
    """x with A x = b by Gaussian elimination with partial pivoting, and False if singular."""
    n = A.shape[0]
    M = A.copy()
    x = b.copy()
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(M[i, k]) > abs(M[p, k]):
                p = i
        if M[p, k] == 0.0:
            return x, False
        if p != k:
            for j in range(n):
                M[k, j], M[p, j] = M[p, j], M[k, j]
            x[k], x[p] = x[p], x[k]
        for i in range(k + 1, n):
            f = M[i, k] / M[k, k]
            for j in range(k, n):
                M[i, j] -= f * M[k, j]
            x[i] -= f * x[k]
    for k in range(n - 1, -1, -1):
        s = x[k]
        for j in range(k + 1, n):
            s -= M[k, j] * x[j]
        x[k] = s / M[k, k]
    return x, True


@numba.njit(cache=True)
def lstsq_normal(A, b):
    """Least squares by the normal equations, lstsq if they are singular."""
    AtA = A.T @ A
    Atb = A.T @ b
    x, ok = solve_small(AtA, Atb)
    if ok:
        return x
    return np.linalg.lstsq(A, b)[0]


@numba.njit(cache=True)
def kept_normal_equations(J, res, w):
    """(JᵀJ, Jᵀr) over the rows with a nonzero weight `w` (Gauss-Newton's step)."""
    m = J.shape[1]
    A = np.zeros((m, m))
    g = np.zeros(m)
    for i in range(J.shape[0]):
        if w[i] == 0.0:
            continue
        for j in range(m):
            g[j] += J[i, j] * res[i]
            for k in range(m):
                A[j, k] += J[i, j] * J[i, k]
    return A, g


@numba.njit(cache=True)
def trim_weights(res, floor):
    """0/1 weights keeping residuals within 2.5 robust sigmas.

    Sigma from the mean absolute residual (x sqrt(pi / 2), a Gaussian's sigma) of
    the residuals within 3 times it, cheaper than a median; at least ``floor``.
    """
    n = res.shape[0]
    s = 0.0
    for i in range(n):
        s += abs(res[i])
    s = 1.2533 * s / max(n, 1)
    s2 = 0.0
    k = 0
    for i in range(n):
        a = abs(res[i])
        if a <= 3 * s:
            s2 += a
            k += 1
    if k:
        s = 1.2533 * s2 / k
    lim = 2.5 * max(s, floor)
    w = np.empty(n)
    for i in range(n):
        w[i] = 1.0 if abs(res[i]) <= lim else 0.0
    return w


@numba.njit(cache=True)
def _mean3(P):
    m = np.zeros(3)
    for i in range(P.shape[0]):
        for j in range(3):
            m[j] += P[i, j]
    return m / max(P.shape[0], 1)


@numba.njit(cache=True)
def _trimmed_rms(res):
    w = trim_weights(res, 0.0015)
    s = 0.0
    sw = 0.0
    for i in range(res.shape[0]):
        s += w[i] * res[i] * res[i]
        sw += w[i]
    return np.sqrt(s / max(sw, 1.0))


@numba.njit(cache=True)
def fit_sphere(P, radius, iterations, c0):
    """Centre, covariance and trimmed RMS of a known-radius sphere (Gauss-Newton)."""
    n = P.shape[0]
    c = c0.copy()
    res = np.empty(n)
    J = np.empty((n, 3))
    for it in range(iterations + 1):
        for i in range(n):
            d0, d1, d2 = P[i, 0] - c[0], P[i, 1] - c[1], P[i, 2] - c[2]
            dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            res[i] = dist - radius
            s = max(dist, 1e-9)
            J[i, 0], J[i, 1], J[i, 2] = d0 / s, d1 / s, d2 / s
        w = trim_weights(res, 0.0015)
        A, g = kept_normal_equations(J, res, w)
        if it == iterations:  # the final evaluation
            s = 0.0
            sw = 0.0
            for i in range(n):
                s += w[i] * res[i] * res[i]
                sw += w[i]
            rms = np.sqrt(s / max(sw, 1.0))
            cov = max(rms, 1e-4) ** 2 * np.linalg.pinv(A)
            return c, cov, rms
        for j in range(3):
            A[j, j] += 1e-9
        step, _ = solve_small(A, g)
        c = c + step
        if step[0] ** 2 + step[1] ** 2 + step[2] ** 2 < 1e-8:
            iterations = it + 1  # evaluate once more at the new centre and stop
    return c, np.zeros((3, 3)), np.inf  # not reached


@numba.njit(cache=True)
def free_sphere_rms(P):
    """Centre, radius (NaN if none) and trimmed RMS of the algebraic sphere fit."""
    n = P.shape[0]
    m = _mean3(P)
    A = np.empty((n, 4))
    b = np.empty(n)
    for i in range(n):
        s = 0.0
        for j in range(3):
            A[i, j] = (P[i, j] - m[j]) * 2.0
            s += A[i, j] * A[i, j]
        A[i, 3] = 1.0
        b[i] = 0.25 * s
    sol = lstsq_normal(A, b)
    c = m + sol[:3]
    r2 = sol[3] + sol[0] * sol[0] + sol[1] * sol[1] + sol[2] * sol[2]
    if not r2 > 0:
        return c, np.nan, np.inf
    r = np.sqrt(r2)
    res = np.empty(n)
    for i in range(n):
        d0, d1, d2 = P[i, 0] - c[0], P[i, 1] - c[1], P[i, 2] - c[2]
        res[i] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - r
    return c, r, _trimmed_rms(res)


@numba.njit(cache=True)
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


@numba.njit(cache=True)
def perp_basis(a):
    if abs(a[0]) < 0.9:
        t = np.array([1.0, 0.0, 0.0])
    else:
        t = np.array([0.0, 1.0, 0.0])
    e1 = _cross(a, t)
    e1 = e1 / np.sqrt(e1 @ e1)
    return e1, _cross(a, e1)


@numba.njit(cache=True)
def axis_circle(P, a):
    """Point on the axis line, radius and RMS of the circle fit along unit axis a."""
    n = P.shape[0]
    m = _mean3(P)
    e1, e2 = perp_basis(a)
    X = np.empty((n, 2))
    A = np.empty((n, 3))
    b = np.empty(n)
    for i in range(n):
        d0, d1, d2 = P[i, 0] - m[0], P[i, 1] - m[1], P[i, 2] - m[2]
        x = d0 * e1[0] + d1 * e1[1] + d2 * e1[2]
        y = d0 * e2[0] + d1 * e2[1] + d2 * e2[2]
        X[i, 0], X[i, 1] = x, y
        A[i, 0], A[i, 1], A[i, 2] = 2.0 * x, 2.0 * y, 1.0
        b[i] = x * x + y * y
    sol = lstsq_normal(A, b)
    r2 = sol[2] + sol[0] ** 2 + sol[1] ** 2
    if not r2 > 0:
        return m, 0.0, np.inf
    r = np.sqrt(r2)
    s = 0.0
    for i in range(n):
        dx, dy = X[i, 0] - sol[0], X[i, 1] - sol[1]
        e = np.sqrt(dx * dx + dy * dy) - r
        s += e * e
    return m + sol[0] * e1 + sol[1] * e2, r, np.sqrt(s / max(n, 1))


@numba.njit(cache=True)
def cylinder_sdf(P, c, a, radius, length, dirs, nd, J):
    """Capped-cylinder signed distance (N,); fills J (N, 3 + nd) when nd >= 0."""
    n = P.shape[0]
    res = np.empty(n)
    for i in range(n):
        d0, d1, d2 = P[i, 0] - c[0], P[i, 1] - c[1], P[i, 2] - c[2]
        t = d0 * a[0] + d1 * a[1] + d2 * a[2]
        r0, r1, r2 = d0 - t * a[0], d1 - t * a[1], d2 - t * a[2]
        rho = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        qr = rho - radius
        qt = abs(t) - 0.5 * length
        pr = max(qr, 0.0)
        pt = max(qt, 0.0)
        out = np.sqrt(pr * pr + pt * pt)
        inside = out == 0
        res[i] = max(qr, qt) if inside else out
        if nd < 0:
            continue
        s = max(rho, 1e-9)
        u0, u1, u2 = r0 / s, r1 / s, r2 / s
        if inside:
            wr = 1.0 if qr >= qt else 0.0
            wt = 1.0 if qr < qt else 0.0
        else:
            safe = max(out, 1e-12)
            wr = pr / safe
            wt = pt / safe
        ws = wt if t >= 0 else -wt
        J[i, 0] = -(wr * u0 + ws * a[0])
        J[i, 1] = -(wr * u1 + ws * a[1])
        J[i, 2] = -(wr * u2 + ws * a[2])
        for k in range(nd):
            e = dirs[k]
            J[i, 3 + k] = ws * (d0 * e[0] + d1 * e[1] + d2 * e[2]) - wr * t * (
                u0 * e[0] + u1 * e[1] + u2 * e[2])
    return res


@numba.njit(cache=True)
def refine_capped_cylinder(P, c, a, radius, length, horizontal, up, a0, phi_max, iterations,
                           fit_size, prior, w_prior, size_lo, size_hi):
    """Levenberg-Marquardt on the capped cylinder's signed distance; (centre, axis, rms,
    radius, length).

    With ``fit_size`` the radius and length are fitted too, each pulled toward
    ``prior`` (radius, length) with its weight ``w_prior`` (2,) (in units of one
    point's squared residual) and kept within [size_lo, size_hi].
    """
    n = P.shape[0]
    b0 = _cross(up, a0)
    phi = 0.0
    c = c.copy()
    a = a.copy()
    if horizontal:
        phi = min(max(np.arctan2(a @ b0, a @ a0), -phi_max), phi_max)
        a = np.cos(phi) * a0 + np.sin(phi) * b0
    lam = 1e-3
    nd = 1 if horizontal else 2
    ns = 2 if fit_size else 0
    m = 3 + nd + ns
    J = np.empty((n, 3 + nd))
    dirs = np.empty((2, 3))
    for _ in range(iterations):
        if horizontal:
            dirs[0] = _cross(up, a)
        else:
            e1, e2 = perp_basis(a)
            dirs[0] = e1
            dirs[1] = e2
        res = cylinder_sdf(P, c, a, radius, length, dirs, nd, J)
        w = trim_weights(res, 0.0015)
        A = np.zeros((m, m))
        g = np.zeros(m)
        row = np.empty(m)
        for i in range(n):
            if w[i] == 0.0:
                continue
            for j in range(3 + nd):
                row[j] = J[i, j]
            if fit_size:
                # d res / d radius = -wr, d res / d length = -wt / 2 (from J's pieces)
                d0, d1, d2 = P[i, 0] - c[0], P[i, 1] - c[1], P[i, 2] - c[2]
                t = d0 * a[0] + d1 * a[1] + d2 * a[2]
                r0, r1, r2 = d0 - t * a[0], d1 - t * a[1], d2 - t * a[2]
                qr = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2) - radius
                qt = abs(t) - 0.5 * length
                pr, pt = max(qr, 0.0), max(qt, 0.0)
                out = np.sqrt(pr * pr + pt * pt)
                if out == 0:
                    wr = 1.0 if qr >= qt else 0.0
                    wt = 1.0 - wr
                else:
                    wr, wt = pr / out, pt / out
                row[3 + nd] = -wr
                row[4 + nd] = -0.5 * wt
            for j in range(m):
                g[j] -= row[j] * res[i]
                for k in range(j, m):  # the upper triangle; A is symmetric
                    A[j, k] += row[j] * row[k]
        for j in range(m):
            for k in range(j):
                A[j, k] = A[k, j]
        if fit_size:
            g[3 + nd] -= w_prior[0] * (radius - prior[0])
            A[3 + nd, 3 + nd] += w_prior[0]
            g[4 + nd] -= w_prior[1] * (length - prior[1])
            A[4 + nd, 4 + nd] += w_prior[1]
        for j in range(m):
            A[j, j] = A[j, j] * (1.0 + lam) + 1e-9
        x, _ = solve_small(A, g)
        step = np.empty(3)
        for j in range(3):
            step[j] = min(max(x[j], -0.02), 0.02)  # trust region: 2 cm per step
        c = c + step
        if horizontal:
            phi = min(max(phi + x[3], -phi_max), phi_max)
            a = np.cos(phi) * a0 + np.sin(phi) * b0
        else:
            v = (a + min(max(x[3], -0.3), 0.3) * dirs[0]
                 + min(max(x[4], -0.3), 0.3) * dirs[1])
            a = v / np.sqrt(v @ v)
        ds = 0.0
        if fit_size:
            dr = min(max(x[3 + nd], -0.01), 0.01)
            dl = min(max(x[4 + nd], -0.02), 0.02)
            radius = min(max(radius + dr, size_lo[0]), size_hi[0])
            length = min(max(length + dl, size_lo[1]), size_hi[1])
            ds = dr * dr + dl * dl
        if step @ step + ds < 1e-8:
            break
    res = cylinder_sdf(P, c, a, radius, length, dirs, -1, J)
    return c, a, _trimmed_rms(res), radius, length


# --------------------------------------------------------------------------
# Region statistics and forward kinematics for self-removal
@numba.njit(cache=True)
def region_stats(pts, labels, n, cls, n_kinds):
    """Per region of labels in [0, n) (-1 skipped): point count, count per colour class
    1..n_kinds (n, n_kinds), the bounding box lo, hi (n, 3) of the points, and the
    points grouped by region (a stable counting sort): region r's point indices
    are order[starts[r]:starts[r + 1]], ascending."""
    count = np.zeros(n, np.int64)
    per_class = np.zeros((n, n_kinds))
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    for k in range(labels.shape[0]):
        r = labels[k]
        if r < 0:
            continue
        count[r] += 1
        c = cls[k]
        if 1 <= c <= n_kinds:
            per_class[r, c - 1] += 1.0
        for j in range(3):
            v = np.float64(pts[k, j])
            if v < lo[r, j]:
                lo[r, j] = v
            if v > hi[r, j]:
                hi[r, j] = v
    starts = np.zeros(n + 1, np.int64)
    for r in range(n):
        starts[r + 1] = starts[r] + count[r]
    fill = starts[:n].copy()
    order = np.empty(starts[n], np.int64)
    for k in range(labels.shape[0]):
        r = labels[k]
        if r >= 0:
            order[fill[r]] = k
            fill[r] += 1
    return count, per_class, lo, hi, order, starts


@numba.njit(cache=True)
def bounds_mean(P):
    """Bounding box lo, hi (3,) and mean (3,) of points (N, 3), N >= 1."""
    lo = P[0].copy()
    hi = P[0].copy()
    s = np.zeros(3)
    for i in range(P.shape[0]):
        for j in range(3):
            v = P[i, j]
            s[j] += v
            if v < lo[j]:
                lo[j] = v
            if v > hi[j]:
                hi[j] = v
    return lo, hi, s / P.shape[0]


@numba.njit(cache=True)
def principal_elongation(P, m):
    """sqrt of the largest over the middle eigenvalue of the covariance of P about m."""
    C = np.zeros((3, 3))
    n = P.shape[0]
    for i in range(n):
        d0, d1, d2 = P[i, 0] - m[0], P[i, 1] - m[1], P[i, 2] - m[2]
        C[0, 0] += d0 * d0
        C[0, 1] += d0 * d1
        C[0, 2] += d0 * d2
        C[1, 1] += d1 * d1
        C[1, 2] += d1 * d2
        C[2, 2] += d2 * d2
    C[1, 0], C[2, 0], C[2, 1] = C[0, 1], C[0, 2], C[1, 2]
    C /= max(n - 1, 1)
    ev = np.linalg.eigvalsh(C)
    return np.sqrt(max(ev[2], 0.0) / max(ev[1], 1e-12))


@numba.njit(cache=True)
def arm_points(theta, lengths, axis_is_x):
    """Joint positions (6, 3) in A of the seed's forward kinematics (kinematics.py):
    R_{n+1} = R_n Rot(axis_n, theta_n), p_{n+1} = p_n + L_n R_{n+1} e_z."""
    R = np.eye(3)
    p = np.zeros((6, 3))
    for n in range(5):
        c, s = np.cos(theta[n]), np.sin(theta[n])
        if axis_is_x[n]:
            Q = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
        else:
            Q = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        R = R @ Q
        for j in range(3):
            p[n + 1, j] = p[n, j] + lengths[n] * R[j, 2]
    return p
