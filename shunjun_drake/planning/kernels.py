"""Compiled (numba) loops of the path collision check (collision.check_collisions).

`corner_steps` bounds how far each arm geometry moves between dense samples;
`pair_lower_bounds` bounds each watched pair's distance at one sample from
bounding volumes (the check's broad phase). Both run on `kinematics_kernels.fk_batch`'s
output. `far_limits` folds the bounds of the pairs needing no query into the motion
budgets, and `first_exceeding` finds where a budget is used up (a scan that stops
there, where numpy compares whole windows). ``cache=True`` keeps the machine code in
``__pycache__``.
"""

import math

import numba
import numpy as np


@numba.njit(cache=True)
def corner_steps(p, R, body, corners, ent_a, ent_g):
    """Bounds on how far each arm geometry moves between consecutive samples [m].

    p (N, 6, 3), R (N, 6, 3, 3): the forward kinematics at N samples; body[g]:
    the arm body of geometry g, fixed at p[:, body] with orientation
    R[:, body + 1]; corners (G, 8, 3): its bounding box in that frame. Returns
    st (N - 1, G + E): for g < G the farthest any corner of g moves in A from
    sample m to m + 1; for entry e (arm body ent_a[e] below geometry ent_g[e])
    the farthest a corner of ent_g[e] moves in body ent_a[e]'s frame
    (origin p[:, a], orientation R[:, a + 1]). A rigid motion moves a point by
    an affine function of it, so no point of the box moves farther than that.
    (Each frame's entries are read once per sample and the distances written out:
    a third of the time of indexing them per corner and comparing array views.)
    """
    n = p.shape[0]
    G = corners.shape[0]
    E = ent_a.shape[0]
    st = np.zeros((max(n - 1, 0), G + E))
    X = np.zeros((2, G, 8, 3))          # corners in A at the previous / this sample
    Y = np.zeros((2, E, 8, 3))          # entry corners in body a's frame
    for m in range(n):
        cur = m % 2
        prv = 1 - cur
        for g in range(G):
            b = body[g]
            p0, p1, p2 = p[m, b, 0], p[m, b, 1], p[m, b, 2]
            r00, r01, r02 = R[m, b + 1, 0, 0], R[m, b + 1, 0, 1], R[m, b + 1, 0, 2]
            r10, r11, r12 = R[m, b + 1, 1, 0], R[m, b + 1, 1, 1], R[m, b + 1, 1, 2]
            r20, r21, r22 = R[m, b + 1, 2, 0], R[m, b + 1, 2, 1], R[m, b + 1, 2, 2]
            for c in range(8):
                x, y, z = corners[g, c, 0], corners[g, c, 1], corners[g, c, 2]
                X[cur, g, c, 0] = p0 + r00 * x + r01 * y + r02 * z
                X[cur, g, c, 1] = p1 + r10 * x + r11 * y + r12 * z
                X[cur, g, c, 2] = p2 + r20 * x + r21 * y + r22 * z
        for e in range(E):
            a = ent_a[e]
            g = ent_g[e]
            o0, o1, o2 = p[m, a, 0], p[m, a, 1], p[m, a, 2]
            s00, s01, s02 = R[m, a + 1, 0, 0], R[m, a + 1, 0, 1], R[m, a + 1, 0, 2]
            s10, s11, s12 = R[m, a + 1, 1, 0], R[m, a + 1, 1, 1], R[m, a + 1, 1, 2]
            s20, s21, s22 = R[m, a + 1, 2, 0], R[m, a + 1, 2, 1], R[m, a + 1, 2, 2]
            for c in range(8):
                d0 = X[cur, g, c, 0] - o0
                d1 = X[cur, g, c, 1] - o1
                d2 = X[cur, g, c, 2] - o2
                Y[cur, e, c, 0] = s00 * d0 + s10 * d1 + s20 * d2
                Y[cur, e, c, 1] = s01 * d0 + s11 * d1 + s21 * d2
                Y[cur, e, c, 2] = s02 * d0 + s12 * d1 + s22 * d2
        if m == 0:
            continue
        for g in range(G):
            st[m - 1, g] = _farthest_corner_step(X, cur, prv, g)
        for e in range(E):
            st[m - 1, G + e] = _farthest_corner_step(Y, cur, prv, e)
    return st


@numba.njit(cache=True, inline="always")
def _farthest_corner_step(X, cur, prv, g):
    """The farthest any of box g's 8 corners X[., g] moves from slot prv to slot cur."""
    best = 0.0
    for c in range(8):
        dx = X[cur, g, c, 0] - X[prv, g, c, 0]
        dy = X[cur, g, c, 1] - X[prv, g, c, 1]
        dz = X[cur, g, c, 2] - X[prv, g, c, 2]
        d = dx * dx + dy * dy + dz * dz
        if d > best:
            best = d
    return math.sqrt(best)


@numba.njit(cache=True)
def pair_lower_bounds(p, R, body, centre, radius, R_AH, c_H, half, wg, wh, sa, sb):
    """Lower bounds on pairs' distances at one sample [m]: world pairs first, then self.

    p (6, 3), R (6, 3, 3): the forward kinematics at the sample; arm geometry g's
    bounding sphere is centre[g] (in its body's frame, body[g]) with radius[g].
    World pair k: the sphere of wg[k] against the bounding box of obstacle wh[k]
    (R_AH, c_H, half, in A). Self pair k: the spheres of sa[k] and sb[k]. A bound
    > 0 holds; a pair that overlaps gets one <= 0.
    """
    G = centre.shape[0]
    cw = np.empty((G, 3))
    for g in range(G):
        b = body[g]
        for r in range(3):
            cw[g, r] = (p[b, r] + R[b + 1, r, 0] * centre[g, 0] + R[b + 1, r, 1] * centre[g, 1]
                        + R[b + 1, r, 2] * centre[g, 2])
    W = wg.shape[0]
    out = np.empty(W + sa.shape[0])
    for k in range(W):
        g = wg[k]
        h = wh[k]
        d2 = 0.0
        for r in range(3):
            # the centre's r-th coordinate in the box frame, outside the box
            x = (R_AH[h, 0, r] * (cw[g, 0] - c_H[h, 0]) + R_AH[h, 1, r] * (cw[g, 1] - c_H[h, 1])
                 + R_AH[h, 2, r] * (cw[g, 2] - c_H[h, 2]))
            o = abs(x) - half[h, r]
            if o > 0.0:
                d2 += o * o
        out[k] = math.sqrt(d2) - radius[g]
    for k in range(sa.shape[0]):
        g = sa[k]
        h = sb[k]
        out[W + k] = (math.sqrt((cw[g, 0] - cw[h, 0]) ** 2 + (cw[g, 1] - cw[h, 1]) ** 2
                                + (cw[g, 2] - cw[h, 2]) ** 2) - radius[g] - radius[h])
    return out


@numba.njit(cache=True)
def far_limits(lb, cols, cap, num_entries):
    """(limits, near): limits[f] the least lower bound lb[k] over the pairs k of entry
    cols[k] whose bound is at least cap (inf where none), and the indices of the others
    (the pairs to query), in order."""
    limits = np.full(num_entries, np.inf)
    near = np.empty(lb.shape[0], dtype=np.int64)
    n = 0
    for k in range(lb.shape[0]):
        if lb[k] < cap:
            near[n] = k
            n += 1
        elif lb[k] < limits[cols[k]]:
            limits[cols[k]] = lb[k]
    return limits, near[:n]


@numba.njit(cache=True)
def first_exceeding(arc, slack, i, limits):
    """The first row m > i with arc[m, f] > arc[i, f] + limits[f] - slack[f] for some
    column f (infinite limits never are), or len(arc). arc is non-decreasing down each
    column (cumulative motion bounds)."""
    n, num = arc.shape
    cols = np.empty(num, dtype=np.int64)
    threshold = np.empty(num)
    k = 0
    for f in range(num):
        if limits[f] < np.inf:
            cols[k] = f
            threshold[k] = arc[i, f] + (limits[f] - slack[f])
            k += 1
    for m in range(i + 1, n):
        for j in range(k):
            if arc[m, cols[j]] > threshold[j]:
                return m
    return n


@numba.njit(cache=True)
def sticks_met(starts, ends, stick_radius, points, radii, clearance):
    """(K,) bool: stick k (segment starts[k] -> ends[k], radius stick_radius) comes within
    clearance of some point (M, 3) of radius radii (M,) (hidden_risk.py). A stick's scan
    stops at its first such point."""
    K = starts.shape[0]
    M = points.shape[0]
    out = np.zeros(K, np.bool_)
    for k in range(K):
        ax, ay, az = starts[k, 0], starts[k, 1], starts[k, 2]
        bx, by, bz = ends[k, 0] - ax, ends[k, 1] - ay, ends[k, 2] - az
        L2 = max(bx * bx + by * by + bz * bz, 1e-12)
        for m in range(M):
            dx, dy, dz = points[m, 0] - ax, points[m, 1] - ay, points[m, 2] - az
            t = min(max((dx * bx + dy * by + dz * bz) / L2, 0.0), 1.0)
            ex, ey, ez = dx - t * bx, dy - t * by, dz - t * bz
            reach = radii[m] + stick_radius + clearance
            if ex * ex + ey * ey + ez * ez < reach * reach:
                out[k] = True
                break
    return out
