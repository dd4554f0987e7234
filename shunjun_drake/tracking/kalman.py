"""A Kalman filter of one target's centre: constant velocity or constant acceleration.

The state is the centre in A and its derivatives, per axis ([p, v] or [p, v, a],
stacked as 3 x order values: x = [p_xyz, v_xyz(, a_xyz)]). The process noise
is the discrete white-noise model of the highest derivative (the opponent's
"jerk" that the model leaves out: a sway reversing, a sudden stop), with
spectral density ``q``; the measurement is the detector's centre with its own
covariance (perception's per-target covariance, through the calibration) as
the noise, floored at ``floor_m`` so that a target seen by many points is not
believed beyond what the calibration and the frame timing allow. numpy only:
a 6 or 9 state filter needs no library, and the closed-form matrices are
tested against known motions.
"""

from __future__ import annotations

import math

import numpy as np

#: The orders the filter knows: 2 (constant velocity), 3 (constant acceleration).
ORDERS = {"velocity": 2, "acceleration": 3}


def transition(dt: float, order: int, memory_s: float = 0.0) -> np.ndarray:
    """F of one axis over dt: p += v dt (+ a dt^2/2), v += a dt; with a memory tau > 0 the
    highest derivative decays as exp(-dt/tau) (Singer's model: a sway reverses, a step
    stops; the prediction's displacement stays bounded by v tau)."""
    F = np.eye(order)
    if memory_s > 0:
        tau, e = memory_s, math.exp(-abs(dt) / memory_s)
        if order == 2:
            F[0, 1], F[1, 1] = tau * (1 - e) * math.copysign(1, dt), e
        else:
            F[0, 1], F[1, 2], F[2, 2] = dt, tau * (1 - e) * math.copysign(1, dt), e
            F[0, 2] = tau * tau * (abs(dt) / tau - 1 + e)
        return F
    for i in range(order):
        for j in range(i + 1, order):
            F[i, j] = dt ** (j - i) / math.factorial(j - i)
    return F


def process_noise(dt: float, order: int, q: float) -> np.ndarray:
    """Q of one axis over dt for white noise of spectral density q on the highest derivative."""
    n = order - 1
    Q = np.empty((order, order))
    for i in range(order):
        for j in range(order):
            a, b = n - i, n - j       # powers of dt in F's column toward the noise
            Q[i, j] = q * dt ** (a + b + 1) / ((a + b + 1) * math.factorial(a) * math.factorial(b))
    return Q


def _per_axis(M: np.ndarray) -> np.ndarray:
    """One axis's (order x order) block on the stacked state (p_xyz, v_xyz, ...)."""
    return np.kron(M, np.eye(3))


class KalmanTrack:
    """Filtered state of one target (see the module docstring).

    Args:
        time_s: the first measurement's time [s].
        position_A: its centre [m]; covariance_A: its (3, 3) covariance [m^2].
        order: 2 (constant velocity) or 3 (constant acceleration).
        q: process noise spectral density [m^2/s^3 for order 2, m^2/s^5 for 3].
        initial_speed_m_s: the prior's standard deviation of the velocity (and of
            the acceleration, per second) before a second frame.
        floor_m: the least standard deviation of a measurement [m].
        memory_s: the highest derivative's correlation time [s] (0: constant; the
            process noise is the constant model's, a bound on the decaying one's).
    """

    def __init__(self, time_s: float, position_A, covariance_A, *, order: int = 2,
                 q: float = 0.5, initial_speed_m_s: float = 0.3, floor_m: float = 0.002,
                 memory_s: float = 0.0):
        if order not in (2, 3):
            raise ValueError(f"order {order}: the filter models 2 (velocity) or 3 (acceleration)")
        self.order, self.q, self.floor_m = order, float(q), float(floor_m)
        self.memory_s = float(memory_s)
        self.time_s = float(time_s)
        n = 3 * order
        self.x = np.zeros(n)
        self.x[:3] = position_A
        self.P = np.zeros((n, n))
        self.P[:3, :3] = self._noise(covariance_A)
        self.P[3:6, 3:6] = np.eye(3) * initial_speed_m_s ** 2
        if order == 3:
            self.P[6:, 6:] = np.eye(3) * (initial_speed_m_s / 0.2) ** 2
        self.updates = 1

    def _noise(self, covariance_A) -> np.ndarray:
        R = np.asarray(covariance_A, float).reshape(3, 3)
        R = 0.5 * (R + R.T)
        return R + np.eye(3) * self.floor_m ** 2

    def propagated(self, time_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(x, P) extrapolated to time_s (before or after the newest measurement)."""
        dt = float(time_s) - self.time_s
        F = _per_axis(transition(dt, self.order, self.memory_s))
        Q = _per_axis(process_noise(abs(dt), self.order, self.q))
        return F @ self.x, F @ self.P @ F.T + Q

    def predict(self, time_s: float) -> None:
        """Move the state to time_s."""
        self.x, self.P = self.propagated(time_s)
        self.time_s = float(time_s)

    def innovation(self, position_A, covariance_A) -> tuple[np.ndarray, np.ndarray]:
        """(measurement - predicted position, its covariance S) at the track's time."""
        return (np.asarray(position_A, float) - self.x[:3],
                self.P[:3, :3] + self._noise(covariance_A))

    def update(self, time_s: float, position_A, covariance_A) -> None:
        """Predict to time_s and fuse one measured centre (Joseph form: P stays symmetric)."""
        self.predict(time_s)
        y, S = self.innovation(position_A, covariance_A)
        n = self.x.size
        PHt = self.P[:, :3]
        K = np.linalg.solve(S, PHt.T).T
        self.x = self.x + K @ y
        IKH = np.eye(n)
        IKH[:, :3] -= K
        self.P = IKH @ self.P @ IKH.T + K @ self._noise(covariance_A) @ K.T
        self.updates += 1

    @property
    def position_A(self) -> np.ndarray:
        return self.x[:3].copy()

    @property
    def velocity_A(self) -> np.ndarray:
        return self.x[3:6].copy()

    @property
    def acceleration_A(self) -> np.ndarray:
        return self.x[6:9].copy() if self.order == 3 else np.zeros(3)
