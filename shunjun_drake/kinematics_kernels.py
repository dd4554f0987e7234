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

