"""Compiled (numba) loop of the hit probability (probability.py): each draw's verdict at
the shinai's first touch of the opponent. ``cache=True`` keeps the machine code in
``__pycache__``.
"""

import math

import numba
import numpy as np

#: Verdicts, as `classify_strike` names them.
VALID, FOUL, WRONG_PART, MISS = 0, 1, 2, 3
#: Solid kinds and roles (probability._Solid).
SPHERE, CYLINDER, BOX = 0, 1, 2
DECLARED, OTHER_TARGET, OBSTACLE = 0, 1, 2


@numba.njit(cache=True)
def solid_distance(x0, x1, x2, kind, centre, R, size):
    """Signed distance [m] of the point (x0, x1, x2) in A from one solid's surface
    (centre (3,), R (3, 3) its frame in A, size (3,): radius; radius and half length;
    half extents)."""
    d0, d1, d2 = x0 - centre[0], x1 - centre[1], x2 - centre[2]
    a = d0 * R[0, 0] + d1 * R[1, 0] + d2 * R[2, 0]
    b = d0 * R[0, 1] + d1 * R[1, 1] + d2 * R[2, 1]
    c = d0 * R[0, 2] + d1 * R[1, 2] + d2 * R[2, 2]
    if kind == SPHERE:
        return math.sqrt(a * a + b * b + c * c) - size[0]
    if kind == CYLINDER:
        u = math.sqrt(a * a + b * b) - size[0]
        v = abs(c) - size[1]
        uo, vo = max(u, 0.0), max(v, 0.0)
        return math.sqrt(uo * uo + vo * vo) + min(max(u, v), 0.0)
    qa, qb, qc = abs(a) - size[0], abs(b) - size[1], abs(c) - size[2]
    oa, ob, oc = max(qa, 0.0), max(qb, 0.0), max(qc, 0.0)
    return math.sqrt(oa * oa + ob * ob + oc * oc) + min(max(qa, max(qb, qc)), 0.0)


@numba.njit(cache=True)
def _touches(w, d, u, v, along_k, offsets, radii, shift_k, valid_point, active_a, active_b,
             kinds, centres, Rs, sizes, roles):
    """What the shinai with its wrist at w, direction d and cross axes u, v touches, as
    flags (touched, an obstacle, by a part not valid, another target, the declared
    target): its spheres p centred at w + along_k[p] d + offsets[p, 0] u + offsets[p, 1] v
    with radius radii[p]; solid s is looked at where active_a[s] or active_b[s]."""
    touched = obstacle = wrong = other = declared = False
    for p in range(along_k.shape[0]):
        a, o0, o1 = along_k[p], offsets[p, 0], offsets[p, 1]
        x0 = w[0] + a * d[0] + o0 * u[0] + o1 * v[0] - shift_k[0]
        x1 = w[1] + a * d[1] + o0 * u[1] + o1 * v[1] - shift_k[1]
        x2 = w[2] + a * d[2] + o0 * u[2] + o1 * v[2] - shift_k[2]
        for s in range(kinds.shape[0]):
            if not (active_a[s] or active_b[s]) or solid_distance(
                    x0, x1, x2, kinds[s], centres[s], Rs[s], sizes[s]) - radii[p] > 0.0:
                continue
            touched = True
            if roles[s] == OBSTACLE:
                obstacle = True
            else:
                if not valid_point[p]:
                    wrong = True
                if roles[s] == OTHER_TARGET:
                    other = True
                else:
                    declared = True
    return touched, obstacle, wrong, other, declared


@numba.njit(cache=True)
def first_touch_verdicts(wrist, direction, cross_u, cross_v, along, offsets, radii, shift,
                         valid_point, active, kinds, centres, Rs, sizes, roles,
                         onset_steps=6):
    """(verdicts (n,), when (n,)): draw k's shinai at time step t, the spheres
    wrist[k, t] + along[k, p] direction[k, t] + offsets[p] . (cross_u, cross_v)[k, t]
    of radius radii[p], against an opponent moved by shift[k], judged at its first touch
    of any solid (solid s is looked at in the steps t where active[t, s]: those within
    the errors' reach): a foul when an obstacle is touched, the wrong part when a point
    not valid_point[p] touches a target, a miss when another target (or nothing, over
    every step) is touched, else valid; when[k] the fractional step of that touch (T:
    none).

    The first touch is placed between the step it is first seen in and the one before
    by `onset_steps` bisections on the straight line between the two shinai poses (a
    2 ms step moves a strike's shinai ~3 mm: a dō and the body behind it can both be
    within it, although the dō was met first)."""
    n, T = wrist.shape[0], wrist.shape[1]
    out = np.full(n, MISS, dtype=np.int64)
    when = np.full(n, float(T))
    w, d, u, v = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for k in range(n):
        for t in range(T):
            flags = _touches(wrist[k, t], direction[k, t], cross_u[k, t], cross_v[k, t],
                             along[k], offsets, radii, shift[k], valid_point, active[t],
                             active[t], kinds, centres, Rs, sizes, roles)
            if not flags[0]:
                continue
            hi = 1.0
            if t > 0:
                lo = 0.0
                for _ in range(onset_steps):
                    f = 0.5 * (lo + hi)
                    for i in range(3):
                        w[i] = wrist[k, t - 1, i] + f * (wrist[k, t, i] - wrist[k, t - 1, i])
                        d[i] = (direction[k, t - 1, i]
                                + f * (direction[k, t, i] - direction[k, t - 1, i]))
                        u[i] = cross_u[k, t - 1, i] + f * (cross_u[k, t, i] - cross_u[k, t - 1, i])
                        v[i] = cross_v[k, t - 1, i] + f * (cross_v[k, t, i] - cross_v[k, t - 1, i])
                    norm = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
                    for i in range(3):
                        d[i] /= norm
                    mid = _touches(w, d, u, v, along[k], offsets, radii, shift[k],
                                   valid_point, active[t - 1], active[t], kinds, centres, Rs,
                                   sizes, roles)
                    if mid[0]:
                        hi, flags = f, mid
                    else:
                        lo = f
            touched, obstacle, wrong, other, declared = flags
            when[k] = t - 1.0 + hi if t > 0 else 0.0
            if obstacle:
                out[k] = FOUL
            elif wrong:
                out[k] = WRONG_PART
            elif declared and not other:
                out[k] = VALID
            break
    return out, when


@numba.njit(cache=True)
def nearest(points, kinds, centres, Rs, sizes):
    """(N, S) the least signed distance [m] of the points (N, P, 3) from each solid."""
    N, P, S = points.shape[0], points.shape[1], kinds.shape[0]
    out = np.full((N, S), np.inf)
    for i in range(N):
        for p in range(P):
            for s in range(S):
                d = solid_distance(points[i, p, 0], points[i, p, 1], points[i, p, 2],
                                   kinds[s], centres[s], Rs[s], sizes[s])
                if d < out[i, s]:
                    out[i, s] = d
    return out
