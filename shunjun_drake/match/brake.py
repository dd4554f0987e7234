"""The 待て as one command: the servos' own controllers brake to where the along-path stop rests.

The lead's decision (issue 13): at a 待て the RefereeSystem commands, in its
first tick, the posture where :func:`~.halt.stop_along` would bring the arm
to rest, once, and then keeps that command. A position servo runs to a new
target time-optimally within its own speed and acceleration (servo_model), so
the servos brake by themselves and the command stops changing at once (the
halt latency is one tick of the referee and one of the servo interface, not
the 110-325 ms of a stepwise stop).

The servos' motion to that command leaves the path (each joint runs on its
own), so before it is sent it is predicted with the servo model of the
controller's robot -- the speed, acceleration and delay the planner uses
(RobotParams velocity_limit_rad_s, acceleration_limit_rad_s2, servo_delay_s,
as a :class:`~shunjun_drake.servo_model.ServoDynamics`) -- and checked like a
plan: within the joint limits, and clear of everything by the planning
model's collision check in the running strike's target context. During its
delay a servo carries on along the path (the commands already sent); then it
runs from that state toward the end posture (:func:`predict_brake`). Only if
the check fails does the RefereeSystem fall back to the stepwise
``stop_along`` (the halt's record counts it: ``halt_fallbacks``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shunjun_drake.match.halt import PathMove, stop_along
from shunjun_drake.planning.collision import PathCollisionError, check_collisions
from shunjun_drake.planning.model import follow_through_context
from shunjun_drake.planning.spline import HermiteSpline
from shunjun_drake.robot import JOINT_NAMES, RobotParams
from shunjun_drake.servo_model import ServoDynamics, advance

#: Spacing of the predicted motion's samples [s].
PREDICT_DT_S = 0.002
#: A brake predicted to last longer than this is refused (a servo that never settles) [s].
MAX_BRAKE_S = 2.0
#: Slack on the joint limits, as for a plan [rad].
LIMIT_TOLERANCE_RAD = 1e-6


@dataclass
class Brake:
    """One 待て's brake: the command, the stop it stands for and the servos' predicted motion."""
    command: np.ndarray          # the end posture sent once [servo rad]
    stop: PathMove               # the along-path stop it ends like (the fallback)
    times: np.ndarray            # predicted motion's times from the 待て [s]
    q: np.ndarray                # (N, 5) predicted servo angles [rad]
    ok: bool = True
    reason: str = ""             # why the one command was refused

    @property
    def duration_s(self) -> float:
        """Time until every servo is predicted at rest on the command [s]."""
        return float(self.times[-1])

    def hold(self) -> "HoldMove":
        return HoldMove(self.command, self.stop.path, self.stop.tau_end, self.duration_s,
                        self.stop.direction)


@dataclass(frozen=True)
class HoldMove:
    """The RefereeSystem's move while the servos brake: the one command, kept, for as long
    as they are predicted to take; then the arm rests on `path` at `tau_end`."""
    command: np.ndarray
    path: HermiteSpline
    tau_end: float
    duration_s: float
    direction: float = 1.0

    def q(self, u: float) -> np.ndarray:
        return self.command


def servo_dynamics(robot: RobotParams) -> ServoDynamics:
    """The servo model the planner plans with: its velocity and acceleration limits, delay."""
    return ServoDynamics(speed_rad_s=list(robot.velocity_limit_rad_s),
                         acceleration_rad_s2=list(robot.acceleration_limit_rad_s2),
                         delay_s=list(robot.servo_delay_s)).validate()


def predict_brake(path: HermiteSpline, move: PathMove, target, dynamics: ServoDynamics,
                  dt_s: float = PREDICT_DT_S) -> tuple[np.ndarray, np.ndarray]:
    """(times, (N, 5) angles) of the servos from the 待て (u = 0 on `move`, the motion the
    arm follows now) once `target` is commanded: joint j follows `move` for its delay,
    then runs toward the target within its speed and acceleration (servo_model.advance)
    until at rest on it."""
    target = np.asarray(target, float)
    n = len(target)
    delay = np.asarray(dynamics.delay_s, float)
    vmax = np.asarray(dynamics.speed_rad_s, float)
    amax = np.asarray(dynamics.acceleration_rad_s2, float)
    steps = int(math.ceil(MAX_BRAKE_S / dt_s))
    times = np.arange(steps + 1) * dt_s
    q_move, v_move, _ = move.joint_motion(times)
    out = np.empty((len(times), n))
    last = 0
    for j in range(n):
        k0 = int(math.ceil(delay[j] / dt_s - 1e-9))
        out[:k0 + 1, j] = q_move[:k0 + 1, j]
        x, v = float(q_move[k0, j]), float(v_move[k0, j])
        k = k0
        while k < steps and not (x == target[j] and v == 0.0):
            x, v = advance(x, v, float(target[j]), float(vmax[j]), float(amax[j]), dt_s)
            k += 1
            out[k, j] = x
        out[k + 1:, j] = x
        last = max(last, k)
    last = min(max(last, 1), steps)
    return times[:last + 1], out[:last + 1]


def plan_brake(path, tau0: float, robot: RobotParams, *, speed: float = 1.0,
               direction: float = 1.0, model=None, target: str | None = None,
               contact_tau: float = math.inf) -> Brake:
    """The 待て's one command from path speed `speed` at τ0 along `path` (servo angles),
    checked (see the module docstring): ``ok`` False names the joint limit or the pair
    that the predicted motion breaks (then use ``stop``, the stepwise stop).

    Args:
        model: the PlanningModel whose scene the motion must keep clear of (None: the
            joint limits only).
        target: the running strike's target (its context lets the shinai touch it),
            None: nothing may be touched.
        contact_tau: the strike's contact on the path: a stop that rests past it is
            checked in the follow-through's context, as the plan's follow-through was
            (the shinai may meet the opponent there, the rest of the arm keeps clear).
    """
    path = HermiteSpline.from_trajectory(path)
    v, a = robot.velocity_limit, robot.acceleration_limit
    stop = stop_along(path, tau0, v, a, speed=speed, direction=direction)
    command = stop.q(stop.duration_s)
    coast = PathMove(path, tau0, direction, speed, stop.ramp_s, 2 * MAX_BRAKE_S, speed,
                     2 * MAX_BRAKE_S)     # the path at the speed of the 待て (delays)
    times, q = predict_brake(path, coast, command, servo_dynamics(robot))
    brake = Brake(command, stop, times, q)
    if np.abs(q[-1] - command).max() > 1e-9:
        brake.ok, brake.reason = False, (f"the servos are not at rest {MAX_BRAKE_S:g} s "
                                         f"after the command")
        return brake
    below = q < robot.lower - LIMIT_TOLERANCE_RAD
    above = q > robot.upper + LIMIT_TOLERANCE_RAD
    if below.any() or above.any():
        k, j = np.argwhere(below | above)[0]
        brake.ok, brake.reason = False, (
            f"joint `{JOINT_NAMES[j]}` would reach {q[k, j]:.3f} rad at {times[k]:.3f} s, "
            f"outside [{robot.lower[j]:.3f}, {robot.upper[j]:.3f}]")
        return brake
    if model is not None and len(times) > 1:
        qd = np.gradient(q, times, axis=0)
        true = HermiteSpline(times, q, qd).offset(robot.offsets)
        try:
            past = target is not None and stop.tau_end > contact_tau
            check_collisions(model, true, follow_through_context(target) if past else target)
        except PathCollisionError as e:
            brake.ok, brake.reason = False, f"the servos' motion to it: {e}"
    return brake
