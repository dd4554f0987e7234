"""Synthetic calibration data from a known truth, for tests and benchmarks.

The truth is the design's: the seed's measured robot and its camera map
S R = [[0.9793281, ...]], t = [133.55, 161.49, 169.74] mm, which factors as
S = diag(1, 1.005, 1.0018) times a rotation of 11.7 degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shunjun_drake.calibration.model import ModelParameters, predict
from shunjun_drake.calibration.samples import CalibrationSample
from shunjun_drake.errors import ConfigError
from shunjun_drake.robot import RobotParams, seed_measured
from shunjun_drake.scene import SEED_SR, SEED_T_C

#: The seed's t [m] (DESIGN.md); its S R is the scene's (the simulated camera's true pose).
SEED_T_M = SEED_T_C
#: S as DESIGN.md states it (the factoring of SEED_SR rounded to the digits given there).
SEED_SCALE = np.array([1.0, 1.005, 1.0018])


def seed_rotation() -> np.ndarray:
    """The rotation in the seed's S R with S = diag(1, 1.005, 1.0018) divided out."""
    M = SEED_SR / SEED_SCALE[:, None]
    U, _, Vt = np.linalg.svd(M)
    return U @ Vt


def true_parameters(robot: RobotParams | None = None) -> ModelParameters:
    """The 15 true parameters: seed_measured's lengths and offsets, the seed camera map."""
    robot = robot or seed_measured()
    p = ModelParameters.from_robot(robot, SR=SEED_SCALE[:, None] * seed_rotation(), t_m=SEED_T_M)
    p.scale_y, p.scale_z = float(SEED_SCALE[1]), float(SEED_SCALE[2])
    return p


@dataclass
class SyntheticData:
    q: np.ndarray            # (N, 5) measured joint angles [rad]
    marker_C: np.ndarray     # (N, 3) noisy markers [m]
    truth: ModelParameters
    outliers: np.ndarray     # indices of gross outliers

    def samples(self) -> list[CalibrationSample]:
        return [CalibrationSample(q_commanded=q.tolist(), q_measured=q.tolist(),
                                  marker_C=m.tolist(), confidence=1.0, time_s=float(i),
                                  pose_index=i)
                for i, (q, m) in enumerate(zip(self.q, self.marker_C))]


def make_synthetic(q: np.ndarray, rng: np.random.Generator, *, noise_m: float = 0.002,
                   outlier_fraction: float = 0.0, outlier_range_m: tuple[float, float] = (0.03, 0.15),
                   truth: ModelParameters | None = None) -> SyntheticData:
    """Markers of the true model at poses q with Gaussian noise (per axis) and gross outliers.

    Gross outliers are displaced by a random direction times a distance drawn
    from ``outlier_range_m`` (a misdetection: the opponent's men, a reflection).

    Raises:
        ConfigError: a negative or non-finite noise, or a fraction outside [0, 1].
    """
    if not (np.isfinite(noise_m) and noise_m >= 0 and 0 <= outlier_fraction <= 1):
        raise ConfigError(f"noise_m = {noise_m} must be finite and >= 0 [m], outlier_fraction "
                          f"= {outlier_fraction} in [0, 1]")
    truth = truth or true_parameters()
    q = np.asarray(q, float)
    m = predict(truth.to_vector(), q) + rng.normal(scale=noise_m, size=(len(q), 3))
    data = SyntheticData(q=q, marker_C=m, truth=truth, outliers=np.zeros(0, int))
    return add_outliers(data, rng, outlier_fraction, outlier_range_m) if outlier_fraction else data


def add_outliers(data: SyntheticData, rng: np.random.Generator, fraction: float = 0.1,
                 range_m: tuple[float, float] = (0.03, 0.15)) -> SyntheticData:
    """The same data with a fraction of its markers displaced grossly (a copy)."""
    n = len(data.q)
    n_out = int(round(fraction * n))
    idx = np.sort(rng.choice(n, size=n_out, replace=False))
    d = rng.normal(size=(n_out, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    m = data.marker_C.copy()
    m[idx] += d * rng.uniform(*range_m, size=(n_out, 1))
    return SyntheticData(q=data.q, marker_C=m, truth=data.truth, outliers=idx)
