"""The seed's 15-parameter camera-arm model, its residuals and analytic Jacobian.

A marker on the shinai tip, seen by the camera, is predicted as::

    m_C = S R(r) tip_A(q; lengths3, [0, o1, o2, o3, o4]) + t,   S = diag(1, s_y, s_z)

with ``tip_A`` the package's forward kinematics (kinematics.tip_and_jacobians,
written once and reused here). Joint 0's offset is a rotation about the arm's
x axis and is absorbed by R, so it is fixed at zero.

The parameter vector x (15,) is laid out as PARAMETER_NAMES. Everything is
vectorised over samples: one call gives every residual and the full (3N, 15)
Jacobian, which is what makes a Drake cost with a hand-made gradient fast.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from shunjun_drake.kinematics import tip_and_jacobians
from shunjun_drake.robot import RobotParams

PARAMETER_NAMES = (
    "rotation_x", "rotation_y", "rotation_z",          # rotation vector R [rad]
    "translation_x", "translation_y", "translation_z",  # t [m]
    "scale_y", "scale_z",                               # S diagonal [-]
    "upper_arm", "lower_arm", "wrist_to_tip",           # lengths3 [m]
    "offset_1", "offset_2", "offset_3", "offset_4",     # joint zero offsets [rad]
)
NUM_PARAMETERS = len(PARAMETER_NAMES)
PARAMETER_UNITS = ("rad",) * 3 + ("m",) * 3 + ("-",) * 2 + ("m",) * 3 + ("rad",) * 4

ROT = slice(0, 3)
TRANS = slice(3, 6)
SCALE = slice(6, 8)
LENGTHS = slice(8, 11)
OFFSETS = slice(11, 15)


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x, the cross-product matrix of a 3-vector."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_from_vector(r: np.ndarray) -> np.ndarray:
    """Rodrigues: the rotation matrix exp([r]x) of a rotation vector r [rad]."""
    r = np.asarray(r, dtype=float)
    theta = float(np.linalg.norm(r))
    K = skew(r)
    if theta < 1e-9:
        return np.eye(3) + K + 0.5 * K @ K
    return (np.eye(3) + np.sin(theta) / theta * K
            + (1.0 - np.cos(theta)) / theta**2 * K @ K)


def vector_from_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation vector of a rotation matrix (inverse of rotation_from_vector)."""
    return Rotation.from_matrix(np.asarray(R, dtype=float)).as_rotvec()


def rotation_derivatives(r: np.ndarray) -> np.ndarray:
    """dR/dr_i for i = 0..2, shape (3, 3, 3) (Gallego & Yezzi 2015, eq. 9)."""
    r = np.asarray(r, dtype=float)
    R = rotation_from_vector(r)
    n2 = float(r @ r)
    out = np.empty((3, 3, 3))
    eye = np.eye(3)
    for i in range(3):
        if n2 < 1e-16:
            out[i] = skew(eye[i])
        else:
            out[i] = (r[i] * skew(r) + skew(np.cross(r, (eye - R) @ eye[i]))) / n2 @ R
    return out


@dataclass
class ModelParameters:
    """The 15 parameters in named form (SI units)."""

    rotation_vector: np.ndarray   # (3,) R as a rotation vector [rad]
    translation_m: np.ndarray     # (3,) t: the arm origin in the camera frame [m]
    scale_y: float                # S[1, 1] [-]
    scale_z: float                # S[2, 2] [-]
    lengths3_m: np.ndarray        # (3,) upper arm, lower arm, wrist-to-tip [m]
    offsets4_rad: np.ndarray      # (4,) zero offsets of joints 1..4 [rad]

    @classmethod
    def from_vector(cls, x: np.ndarray) -> "ModelParameters":
        x = np.asarray(x, dtype=float)
        if x.shape != (NUM_PARAMETERS,):
            raise ValueError(f"expected {NUM_PARAMETERS} parameters, got shape {x.shape}")
        return cls(x[ROT].copy(), x[TRANS].copy(), float(x[6]), float(x[7]),
                   x[LENGTHS].copy(), x[OFFSETS].copy())

    def to_vector(self) -> np.ndarray:
        return np.concatenate([self.rotation_vector, self.translation_m,
                               [self.scale_y, self.scale_z], self.lengths3_m,
                               self.offsets4_rad]).astype(float)

    @classmethod
    def from_robot(cls, robot: RobotParams, *, SR: np.ndarray | None = None,
                   t_m: np.ndarray | None = None) -> "ModelParameters":
        """The robot's lengths and offsets 1..4 with a camera map S R (default I), t."""
        S, R = factor_scale_rotation(np.eye(3) if SR is None else SR)
        return cls(vector_from_rotation(R), np.zeros(3) if t_m is None else np.asarray(t_m, float),
                   float(S[1]), float(S[2]), robot.lengths3_m.copy(), robot.offsets[1:].copy())

    @property
    def offsets5_rad(self) -> np.ndarray:
        return np.concatenate([[0.0], self.offsets4_rad])

    @property
    def rotation(self) -> np.ndarray:
        return rotation_from_vector(self.rotation_vector)

    @property
    def scale(self) -> np.ndarray:
        return np.array([1.0, self.scale_y, self.scale_z])

    @property
    def SR(self) -> np.ndarray:
        return self.scale[:, None] * self.rotation


def factor_scale_rotation(SR: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split S R into S = diag(1, s_y, s_z) (row norms, s_x fixed at 1) and a rotation.

    The seed's S scales camera axes, so rows of S R carry it; s_x is taken as
    1 (the third scale is equivalent to scaling the links). The rotation is
    the nearest orthonormal matrix (SVD) to S^-1 S R.
    """
    SR = np.asarray(SR, dtype=float)
    s = np.linalg.norm(SR, axis=1)
    s = s / s[0]
    U, _, Vt = np.linalg.svd(SR / s[:, None])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        raise ValueError("S R has a negative determinant: it is not a scaled rotation")
    return s, R


def predict(x: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Predicted marker positions in the camera frame [m], shape (N, 3)."""
    p = ModelParameters.from_vector(x)
    tip, _, _ = tip_and_jacobians(np.atleast_2d(q), p.lengths3_m, p.offsets5_rad)
    return tip @ p.SR.T + p.translation_m


def residuals_and_jacobian(x: np.ndarray, q: np.ndarray, marker_C: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Residuals predicted - measured (N, 3) [m] and d residual / d x (N, 3, 15)."""
    p = ModelParameters.from_vector(x)
    q = np.atleast_2d(q)
    tip, J_q, J_len = tip_and_jacobians(q, p.lengths3_m, p.offsets5_rad)
    R = p.rotation
    s = p.scale
    SR = s[:, None] * R
    Rp = tip @ R.T                                         # (N, 3)
    res = Rp * s + p.translation_m - marker_C
    n = q.shape[0]
    J = np.empty((n, 3, NUM_PARAMETERS))
    dR = rotation_derivatives(p.rotation_vector)           # (3, 3, 3)
    J[:, :, ROT] = np.einsum("i,kij,nj->nik", s, dR, tip)
    J[:, :, TRANS] = np.eye(3)
    J[:, :, 6:8] = 0.0
    J[:, 1, 6] = Rp[:, 1]
    J[:, 2, 7] = Rp[:, 2]
    J[:, :, LENGTHS] = SR @ J_len
    J[:, :, OFFSETS] = SR @ J_q[:, :, 1:]
    return res, J


def kabsch(P: np.ndarray, Q: np.ndarray, weights: np.ndarray | None = None
           ) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form rigid fit (Kabsch): R, t minimising sum w |R P_i + t - Q_i|^2."""
    P = np.asarray(P, float)
    Q = np.asarray(Q, float)
    w = np.ones(len(P)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    pc, qc = w @ P, w @ Q
    H = (P - pc).T @ ((Q - qc) * w[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, qc - R @ pc
