"""Compiled (numba) forward kinematics of kinematics.py for float batches.

The planner evaluates the arm at thousands of samples per plan (path checks,
contact and depth profiles); numpy's batched 3x3 products cost ~0.2 ms per
call there, this loop a few microseconds. It computes exactly the moving-axis
product of `kinematics.forward_kinematics` (same order of operations up to
rounding), which stays the reference for every other scalar type.
``cache=True`` keeps the machine code in ``__pycache__``.
"""

import math

import numba
import numpy as np


@numba.njit(cache=True)
def fk_batch(theta, lengths, axis_is_x):
    """(p (N, 6, 3), R (N, 6, 3, 3)) for true joint angles theta (N, 5) [rad],
    link lengths (5,) [m] and each joint's axis (True: x, False: z)."""
    n = theta.shape[0]
    p = np.zeros((n, 6, 3))
    R = np.zeros((n, 6, 3, 3))
    for k in range(n):
        R[k, 0, 0, 0] = 1.0
        R[k, 0, 1, 1] = 1.0
        R[k, 0, 2, 2] = 1.0
        for j in range(5):
            c = math.cos(theta[k, j])
            s = math.sin(theta[k, j])
            for r in range(3):
                a0 = R[k, j, r, 0]
                a1 = R[k, j, r, 1]
                a2 = R[k, j, r, 2]
                if axis_is_x[j]:
                    # columns 1, 2 turn about x
                    R[k, j + 1, r, 0] = a0
                    R[k, j + 1, r, 1] = a1 * c + a2 * s
                    R[k, j + 1, r, 2] = -a1 * s + a2 * c
                else:
                    # columns 0, 1 turn about z
                    R[k, j + 1, r, 0] = a0 * c + a1 * s
                    R[k, j + 1, r, 1] = -a0 * s + a1 * c
                    R[k, j + 1, r, 2] = a2
                p[k, j + 1, r] = p[k, j, r] + lengths[j] * R[k, j + 1, r, 2]
    return p, R



@numba.njit(cache=True)
def tip_jacobian_batch(p, R, axis_is_x):
    """d(tip)/dq (N, 3, 5) from fk_batch's (p, R): column n is joint n's axis in A
    (R[:, n + 1]'s x or z column) crossed with tip - p[:, n], in numpy.cross's order of
    operations (the same floats as `kinematics.tip_jacobian`'s numpy expression)."""
    n = p.shape[0]
    J = np.empty((n, 3, 5))
    for k in range(n):
        for j in range(5):
            col = 0 if axis_is_x[j] else 2
            a0 = R[k, j + 1, 0, col]
            a1 = R[k, j + 1, 1, col]
            a2 = R[k, j + 1, 2, col]
            b0 = p[k, 5, 0] - p[k, j, 0]
            b1 = p[k, 5, 1] - p[k, j, 1]
            b2 = p[k, 5, 2] - p[k, j, 2]
            J[k, 0, j] = a1 * b2 - a2 * b1
            J[k, 1, j] = a2 * b0 - a0 * b2
            J[k, 2, j] = a0 * b1 - a1 * b0
    return J
