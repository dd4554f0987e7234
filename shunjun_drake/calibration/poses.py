"""Calibration poses: inside the joint limits, seen by the camera, clear of the
floor, the stand and the camera, and chosen so every parameter is observable.

Candidates are random joint vectors within RobotParams' limits whose marker
(the shinai tip) the camera model sees and whose joints stay in the free
workspace; a greedy D-optimal selection on the 15-parameter Jacobian then
picks the poses that most increase log det(J^T J) of the column-normalised
Jacobian, and reports its condition number.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from shunjun_drake.calibration.model import NUM_PARAMETERS, ModelParameters, predict, residuals_and_jacobian
from shunjun_drake.calibration.solver import observability
from shunjun_drake.errors import CalibrationError
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.robot import RobotParams, nominal
from shunjun_drake.scene import SEED_SR, SEED_T_C

log = logging.getLogger(__name__)


@dataclass
class CameraModel:
    """A DS325-like depth camera: pinhole intrinsics and working range."""

    width: int = 320
    height: int = 240
    fov_x_deg: float = 74.0      # horizontal field of view
    min_depth_m: float = 0.15
    max_depth_m: float = 1.0
    margin_px: float = 12.0      # keep the marker this far inside the image

    @property
    def focal_px(self) -> float:
        return self.width / 2 / math.tan(math.radians(self.fov_x_deg) / 2)

    def pixels(self, p_C: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates (u right, v down) of points in the optical frame."""
        p_C = np.atleast_2d(p_C)
        f = self.focal_px
        z = np.where(p_C[:, 2] > 1e-9, p_C[:, 2], np.nan)
        return np.stack([self.width / 2 + f * p_C[:, 0] / z,
                         self.height / 2 + f * p_C[:, 1] / z], axis=1)

    def sees(self, p_C: np.ndarray) -> np.ndarray:
        """(N,) True where a point is in range and inside the image with the margin."""
        p_C = np.atleast_2d(p_C)
        uv = self.pixels(p_C)
        with np.errstate(invalid="ignore"):
            return ((p_C[:, 2] >= self.min_depth_m) & (p_C[:, 2] <= self.max_depth_m)
                    & (uv[:, 0] >= self.margin_px) & (uv[:, 0] <= self.width - self.margin_px)
                    & (uv[:, 1] >= self.margin_px) & (uv[:, 1] <= self.height - self.margin_px))


@dataclass
class Workspace:
    """Free space for the arm in the arm frame A (x right, y down, z forward) [m].

    A simple stand-in for a SceneGraph check: the floor is a plane below the
    shoulder, the stand a vertical column under it, the camera a sphere.
    """

    floor_y_m: float = 0.30            # floor at y_A = this (scene: shoulder 0.30 m up; y down)
    clearance_m: float = 0.05          # every joint and the tip stay this far from obstacles
    stand_half_width_m: float = 0.08   # column |x|, |z| <= this, for y_A >= stand_top_y_m
    stand_top_y_m: float = 0.06
    camera_keepout_m: float = 0.12     # radius around the camera centre
    max_forward_m: float = float("inf")  # stay behind z_A = this (e.g. the opponent's front)

    def free(self, points_A: np.ndarray, camera_A: np.ndarray) -> np.ndarray:
        """(N,) True where all points (N, K, 3) of a pose are in free space."""
        c = self.clearance_m
        above_floor = (points_A[..., 1] <= self.floor_y_m - c).all(axis=-1)
        w = self.stand_half_width_m + c
        in_stand = ((np.abs(points_A[..., 0]) <= w) & (np.abs(points_A[..., 2]) <= w)
                    & (points_A[..., 1] >= self.stand_top_y_m - c))
        near_cam = np.linalg.norm(points_A - camera_A, axis=-1) <= self.camera_keepout_m
        behind = (points_A[..., 2] <= self.max_forward_m - c).all(axis=-1)
        return above_floor & behind & ~in_stand.any(axis=-1) & ~near_cam.any(axis=-1)


@dataclass
class PoseSet:
    q: np.ndarray                  # (N, 5) servo angles [rad]
    condition_number: float        # of the column-normalised 15-parameter Jacobian
    log_det: float
    candidates: int                # how many feasible candidates were considered


def _column_scale(x: np.ndarray, q: np.ndarray) -> np.ndarray:
    _, J = residuals_and_jacobian(x, q, np.zeros((len(q), 3)))
    return np.linalg.norm(J.reshape(-1, NUM_PARAMETERS), axis=0) / np.sqrt(len(q))


def feasible_candidates(robot: RobotParams, params: ModelParameters, rng: np.random.Generator,
                        *, n: int = 4000, camera: CameraModel | None = None,
                        workspace: Workspace | None = None, limit_margin_rad: float = 0.05
                        ) -> np.ndarray:
    """Random poses within the joint limits that the camera sees and that are collision-free."""
    camera = camera or CameraModel()
    workspace = workspace or Workspace()
    lo, hi = robot.lower + limit_margin_rad, robot.upper - limit_margin_rad
    q = rng.uniform(lo, hi, size=(n, len(lo)))
    x = params.to_vector()
    seen = camera.sees(predict(x, q))
    p, _ = forward_kinematics(q, params.lengths3_m, params.offsets5_rad)
    # The camera centre in A: p_A = R^T S^-1 (0 - t).
    cam_A = params.rotation.T @ (-params.translation_m / params.scale)
    # Joints, tip and link midpoints must all be in free space.
    pts = np.concatenate([p[:, 1:, :], 0.5 * (p[:, 1:, :] + p[:, :-1, :])], axis=1)
    free = workspace.free(pts, cam_A)
    return q[seen & free]


def generate_poses(n: int = 50, *, robot: RobotParams | None = None,
                   params: ModelParameters | None = None, rng: np.random.Generator | None = None,
                   camera: CameraModel | None = None, workspace: Workspace | None = None,
                   candidates: int = 4000) -> PoseSet:
    """Greedy D-optimal poses for the 15-parameter calibration.

    Args:
        n: number of poses.
        robot: joint limits (and the model if ``params`` is None).
        params: the current best model of camera and arm (e.g. the ruler
            model with the camera's mounting pose, or a previous calibration).
        rng: a seeded numpy Generator.

    Raises:
        CalibrationError: n < 1, or too few feasible poses exist (camera not
            looking at the arm's workspace, or the workspace too tight).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise CalibrationError(f"n = {n!r} poses: ask for at least one")
    robot = robot or nominal()
    rng = rng or np.random.default_rng(0)
    if params is None:
        params = ModelParameters.from_robot(robot, SR=SEED_SR, t_m=SEED_T_C)
    q = feasible_candidates(robot, params, rng, n=candidates, camera=camera, workspace=workspace)
    if len(q) < max(n, 8):
        raise CalibrationError(
            f"only {len(q)} of {candidates} random poses are visible and collision-free; need "
            f"{n}. Check the camera pose (translation {params.translation_m} m) and the workspace")
    x = params.to_vector()
    _, J = residuals_and_jacobian(x, q, np.zeros((len(q), 3)))
    J = J / _column_scale(x, q)                       # (M, 3, 15), unit-free columns
    chosen: list[int] = []
    info = 1e-6 * np.eye(NUM_PARAMETERS)
    available = np.ones(len(q), bool)
    for _ in range(n):
        Minv = np.linalg.inv(info)
        # det(I3 + J_c Minv J_c^T) for every candidate: the gain in log det.
        G = np.einsum("mik,kl,mjl->mij", J, Minv, J) + np.eye(3)
        gain = np.linalg.slogdet(G)[1]
        gain[~available] = -np.inf
        best = int(np.argmax(gain))
        chosen.append(best)
        available[best] = False
        info = info + J[best].T @ J[best]
    Q = _order_by_travel(q[chosen])
    cond, _, _ = observability(x, Q, np.zeros((n, 3)))
    logdet = float(np.linalg.slogdet(info)[1])
    log.info("generated %d poses from %d candidates; condition number %.1f", n, len(q), cond)
    return PoseSet(q=Q, condition_number=cond, log_det=logdet, candidates=len(q))


def _order_by_travel(q: np.ndarray) -> np.ndarray:
    """Greedy nearest-neighbour order (joint space), so the arm travels little between poses."""
    left = list(range(len(q)))
    order = [left.pop(0)]
    while left:
        d = np.abs(q[left] - q[order[-1]]).max(axis=1)
        order.append(left.pop(int(np.argmin(d))))
    return q[order]
