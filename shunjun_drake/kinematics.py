"""The seed's forward kinematics, written once for floats, AutoDiffXd and Expression.

Arm base frame A: origin on the shoulder-pitch axis; at q = 0 the arm points
along +z, pitch axes along x (x right, y down, z forward, like the camera's
optical frame). Joints: shoulder pitch Rx, upper-arm twist Rz, elbow pitch Rx,
forearm twist Rz, wrist pitch Rx. Each joint turns about its own moving axis::

    R_{n+1} = R_n . R_axis(theta_n),   p_{n+1} = p_n + L_n R_{n+1} e_z

with theta_n = q_n + offset_n (q the servo angle, offset the zero trim). The
twist axes lie along their links, so only L0+L1 and L2+L3 affect the tip.

Every function accepts ``q`` of shape (5,) or (N, 5) with any numpy dtype
whose elements support ``cos``/``sin`` (float, ``AutoDiffXd``,
``symbolic.Expression``), so the same code serves simulation checks,
calibration and IK.
"""

from __future__ import annotations

import numpy as np

from shunjun_drake.kinematics_kernels import fk_batch, tip_jacobian_batch  # compiled, same floats
from shunjun_drake.robot import JOINT_AXES, NUM_JOINTS


def _as_lengths5(lengths) -> np.ndarray:
    """[L0..L4] from either 5 link lengths or the 3 calibrated sums."""
    lengths = np.asarray(lengths)
    if lengths.shape == (5,):
        return lengths
    if lengths.shape == (3,):
        zero = lengths[0] * 0
        return np.array([lengths[0], zero, lengths[1], zero, lengths[2]], dtype=lengths.dtype)
    raise ValueError(f"lengths must have 5 entries [L0..L4] or 3 sums "
                     f"[upper arm, lower arm, wrist-to-tip]; got shape {lengths.shape}")


def _axis_rotation(axis: str, theta: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about x or z, elementwise over theta."""
    c, s = np.cos(theta), np.sin(theta)
    if theta.dtype != object:  # floats: fill a preallocated array (several times faster)
        R = np.zeros(np.shape(theta) + (3, 3))
        i, j, k = (1, 2, 0) if axis == "x" else (0, 1, 2)
        R[..., k, k] = 1.0
        R[..., i, i] = c
        R[..., j, j] = c
        R[..., i, j] = -s
        R[..., j, i] = s
        return R
    one = c * 0 + 1
    zero = c * 0
    if axis == "x":
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    else:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


_AXIS_IS_X = np.array([axis == "x" for axis in JOINT_AXES])


def forward_kinematics(q, lengths, offsets=None):
    """Every joint position and frame of the arm.

    Args:
        q: servo joint angles [rad], shape (5,) or (N, 5).
        lengths: [L0..L4] or the 3 sums [upper arm, lower arm, wrist-to-tip] [m].
        offsets: zero offsets added to q (true angle = q + offset) [rad], or None.

    Returns:
        (p, R): p has shape (..., 6, 3) with p[..., 0] the shoulder (origin),
        p[..., n] the position of joint n, p[..., 5] the shinai tip; R has shape
        (..., 6, 3, 3) with R[..., n+1] the orientation of link n in A.
    """
    q = np.asarray(q)
    if q.shape[-1] != NUM_JOINTS:
        raise ValueError(f"q must end in {NUM_JOINTS} joint angles; got shape {q.shape}")
    with np.errstate(invalid="ignore"):  # object arrays (Expression) trip numpy's checks
        theta = q if offsets is None else q + np.asarray(offsets)
    L = _as_lengths5(lengths)
    batch = theta.shape[:-1]
    if theta.dtype == np.float64 and L.dtype == np.float64:
        p, R = fk_batch(np.ascontiguousarray(theta.reshape(-1, NUM_JOINTS)), L, _AXIS_IS_X)
        return p.reshape(batch + (6, 3)), R.reshape(batch + (6, 3, 3))
    eye = np.broadcast_to(np.eye(3), batch + (3, 3))
    R = eye.astype(theta.dtype) if theta.dtype != object else np.array(eye, dtype=object)
    p = np.zeros(batch + (3,), dtype=theta.dtype if theta.dtype == object else float)
    if theta.dtype == object:
        with np.errstate(invalid="ignore"):
            p = p * theta[..., :1]  # an array of the same scalar type (zeros)
    Rs, ps = [R], [p]
    with np.errstate(invalid="ignore"):  # object arrays (Expression) trip numpy's checks
        for n in range(NUM_JOINTS):
            R = R @ _axis_rotation(JOINT_AXES[n], theta[..., n])
            p = p + L[n] * R[..., :, 2]
            Rs.append(R)
            ps.append(p)
    return np.stack(ps, axis=-2), np.stack(Rs, axis=-3)


def tip_position(q, lengths, offsets=None):
    """The shinai tip p5 in A [m], shape (..., 3)."""
    p, _ = forward_kinematics(q, lengths, offsets)
    return p[..., 5, :]


def joint_axes_in_A(R: np.ndarray) -> np.ndarray:
    """Unit axis of each joint in A, shape (..., 5, 3), from forward_kinematics' R."""
    cols = {"x": 0, "z": 2}
    return np.stack([R[..., n + 1, :, cols[JOINT_AXES[n]]] for n in range(NUM_JOINTS)], axis=-2)


def tip_jacobian(q, lengths, offsets=None):
    """d(tip)/dq, shape (..., 3, 5): axis_n x (tip - p_n) for each joint n (float batches
    in `kinematics_kernels.tip_jacobian_batch`, the same floats)."""
    p, R = forward_kinematics(q, lengths, offsets)
    if p.dtype == np.float64:
        batch = p.shape[:-2]
        J = tip_jacobian_batch(p.reshape(-1, 6, 3), R.reshape(-1, 6, 3, 3), _AXIS_IS_X)
        return J.reshape(batch + (3, NUM_JOINTS))
    axes = joint_axes_in_A(R)
    tip = p[..., 5:6, :]
    cols = np.cross(axes, tip - p[..., :NUM_JOINTS, :])
    return np.swapaxes(cols, -1, -2)


def tip_and_jacobians(q, lengths3, offsets=None):
    """Tip position and its derivatives, vectorised over samples (floats).

    Returns:
        tip (..., 3); J_q (..., 3, 5) = d tip / d q (equal to d tip / d offsets);
        J_len (..., 3, 3) = d tip / d [upper arm, lower arm, wrist-to-tip].
    """
    p, R = forward_kinematics(q, lengths3, offsets)
    axes = joint_axes_in_A(R)
    tip = p[..., 5, :]
    J_q = np.swapaxes(np.cross(axes, tip[..., None, :] - p[..., :NUM_JOINTS, :]), -1, -2)
    # Link n's direction is R_{n+1} e_z; twists keep it, so R2 e_z = R1 e_z etc.
    J_len = np.stack([R[..., 1, :, 2], R[..., 3, :, 2], R[..., 5, :, 2]], axis=-1)
    return tip, J_q, J_len
