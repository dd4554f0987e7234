"""Moves along a certified path at a scaled speed: the 待て's stop, the way back to chudan.

A strike's plan q(τ) was checked for collisions and limits at path speed
τ̇ = 1. Slowing down along the same path keeps it collision free (the arm
stays on the checked geometry) and keeps the velocities within the limits
(τ̇ ≤ 1); the accelerations are q'' τ̇² + q' τ̈, so the ramp's τ̈ = ±1/T is
chosen (the shortest T on a grid) such that every joint stays within its
acceleration limit at samples along the move, with the plan's own
accelerations included. Where the plan already brakes a joint at its limit
(a time-optimal plan does, most of the time), slowing the path at once would
brake that joint harder for any T, so the stop first coasts along the plan
(τ̇ held, as planned) for the shortest time on a grid after which a ramp fits,
at most to the plan's end where it rests by itself.

:func:`stop_along` is the 待て: from path speed `speed` to rest as fast as the
limits allow. :func:`move_along` goes from rest at τa to rest at τb (either
direction: back along a swing to chudan). :func:`straight_path` is the joint-space
segment a move from a free (moved) posture follows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shunjun_drake.planning.spline import HermiteSpline

#: Ramp times tried, shortest first [s].
RAMP_GRID_S = tuple(0.01 * 1.2 ** k for k in range(40))
#: Coasts before a stop's ramp tried, shortest first [s] (the servo interface's period).
COAST_STEP_S = 0.01
#: Samples per move at which the limits are checked.
CHECK_SAMPLES = 80


@dataclass(frozen=True)
class PathMove:
    """τ(u) along `path` for u in [0, duration_s]: path speed ramps by ±1/ramp_s, at most 1."""
    path: HermiteSpline
    tau0: float
    direction: float          # +1 forward, -1 back along the path
    speed0: float             # path speed at u = 0 (0..1)
    ramp_s: float             # time to change the path speed by 1 [s]
    cruise_s: float           # time at the peak speed [s]
    peak: float               # the peak path speed
    duration_s: float

    def sigma(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance along the path, its speed and acceleration at times u."""
        u = np.clip(np.atleast_1d(np.asarray(u, float)), 0.0, self.duration_s)
        a = 1.0 / self.ramp_s
        t1 = (self.peak - self.speed0) / a                 # end of the speed-up
        t2 = t1 + self.cruise_s                            # end of the cruise
        s1 = self.speed0 * t1 + 0.5 * a * t1 * t1
        s2 = s1 + self.peak * self.cruise_s
        up = u < t1
        cruise = ~up & (u < t2)
        w = u - t2
        s = np.where(up, self.speed0 * u + 0.5 * a * u * u,
                     np.where(cruise, s1 + self.peak * (u - t1),
                              s2 + self.peak * w - 0.5 * a * w * w))
        sd = np.where(up, self.speed0 + a * u, np.where(cruise, self.peak, self.peak - a * w))
        sdd = np.where(up, a, np.where(cruise, 0.0, -a))
        rest = u >= self.duration_s
        return s, np.where(rest, 0.0, np.maximum(sd, 0.0)), np.where(rest, 0.0, sdd)

    def tau(self, u) -> np.ndarray:
        return self.tau0 + self.direction * self.sigma(u)[0]

    @property
    def tau_end(self) -> float:
        return float(self.tau(self.duration_s)[0])

    def q(self, u: float) -> np.ndarray:
        return self.path.eval([float(self.tau(u)[0])])[0]

    def joint_motion(self, u) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, q̇, q̈ (len(u), n) along the move."""
        s, sd, sdd = self.sigma(u)
        tau = self.tau0 + self.direction * s
        q, dq, ddq = self.path.eval_all(tau)
        d = self.direction
        return q, dq * (d * sd)[:, None], ddq * (sd * sd)[:, None] + dq * (d * sdd)[:, None]


def _profile(path, tau0, direction, speed0, distance, ramp_s, coast_s=0.0) -> PathMove:
    """Rest (or speed0) to rest over `distance` of path (stop only: distance None, after
    coasting at speed0 for coast_s)."""
    a = 1.0 / ramp_s
    if distance is None:                                   # stop from speed0
        return PathMove(path, tau0, direction, speed0, ramp_s, coast_s, speed0,
                        coast_s + speed0 / a)
    if distance <= 0.0:
        return PathMove(path, tau0, direction, 0.0, ramp_s, 0.0, 0.0, 0.0)
    peak = min(1.0, math.sqrt(a * distance))               # triangular when short
    cruise = max(0.0, distance - peak * peak / a) / peak
    return PathMove(path, tau0, direction, 0.0, ramp_s, cruise, peak, 2 * peak / a + cruise)


def _within(move: PathMove, velocity_limit, acceleration_limit) -> bool:
    if move.duration_s <= 0.0:
        return True
    u = np.linspace(0.0, move.duration_s, CHECK_SAMPLES)
    _, qd, qdd = move.joint_motion(u)
    return bool((np.abs(qd) <= velocity_limit * (1 + 1e-6)).all()
                and (np.abs(qdd) <= acceleration_limit * (1 + 1e-6)).all())


def _fastest(make, velocity_limit, acceleration_limit) -> PathMove:
    v, a = np.asarray(velocity_limit, float), np.asarray(acceleration_limit, float)
    for ramp in RAMP_GRID_S:
        move = make(ramp)
        if _within(move, v, a):
            return move
    return move       # the slowest ramp tried (its accelerations are the plan's, scaled down)


def stop_along(path, tau0: float, velocity_limit, acceleration_limit, *,
               speed: float = 1.0, direction: float = 1.0) -> PathMove:
    """The quickest stop from path speed `speed` at τ0 that keeps every joint within its
    limits (the arm stays on the path): a coast along the plan, then the shortest ramp
    that fits after it; the shortest such stop on the grids."""
    path = HermiteSpline.from_trajectory(path)
    v, a = np.asarray(velocity_limit, float), np.asarray(acceleration_limit, float)
    speed = float(speed)
    left = (path.end_time() - tau0) if direction > 0 else (tau0 - path.start_time())
    coast_max = max(left, 0.0) / speed if speed > 0 else 0.0
    end = path.end_time() if direction > 0 else path.start_time()
    best = None       # the plan's own stop: coast to its end, where it is at rest
    to_end = PathMove(path, tau0, direction, speed, RAMP_GRID_S[0], coast_max, speed, coast_max)
    if np.abs(path.eval([end], 1)).max() < 1e-6 and _within(to_end, v, a):
        best = to_end
    for k in range(int(coast_max / COAST_STEP_S) + 1):
        coast = k * COAST_STEP_S
        if best is not None and coast >= best.duration_s:
            break
        for ramp in RAMP_GRID_S:
            move = _profile(path, tau0, direction, speed, None, ramp, coast)
            if best is not None and move.duration_s >= best.duration_s:
                break
            if _within(move, v, a):
                best = move
                break
    # none fits: the slowest ramp from now (its accelerations are the plan's, scaled down)
    return best or _profile(path, tau0, direction, speed, None, RAMP_GRID_S[-1])


def move_along(path, tau_from: float, tau_to: float, velocity_limit,
               acceleration_limit) -> PathMove:
    """From rest at τ_from to rest at τ_to along the path, as fast as the limits allow."""
    path = HermiteSpline.from_trajectory(path)
    d = 1.0 if tau_to >= tau_from else -1.0
    return _fastest(lambda r: _profile(path, tau_from, d, 0.0, abs(tau_to - tau_from), r),
                    velocity_limit, acceleration_limit)


def straight_path(q_from, q_to, velocity_limit) -> HermiteSpline:
    """The joint-space segment q_from -> q_to, timed at the slowest joint's velocity limit."""
    q_from, q_to = np.asarray(q_from, float), np.asarray(q_to, float)
    T = max(float(np.max(np.abs(q_to - q_from) / np.asarray(velocity_limit, float))), 1e-3)
    return HermiteSpline([0.0, T], np.array([q_from, q_to]), np.array([(q_to - q_from) / T] * 2))
