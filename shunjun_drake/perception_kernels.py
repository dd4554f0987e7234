"""Compiled (numba) loops of perception.py: crop and colour class, self-removal, region growing.

Each kernel is a plain loop over pixels or points that computes exactly
what the documented numpy steps compute (same float32 tests, same order of
operations), so perception.py's results do not depend on it. The kernels
are compiled on first call (``cache=True`` keeps the machine code in
``__pycache__``, so later processes load it in a fraction of a second); time
perception only after one warm-up call.
"""

import numpy as np
import numba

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
    """Region labels (N,) in [0, n) or -1, and n (see perception.grow_regions).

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
