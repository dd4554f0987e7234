"""Wind-ups made from the strike posture itself, tried before the named ones.

* `retract_windups` -- a thrust's pull-back: the strike posture drawn back along
  the shinai, its direction kept, so the thrust comes in along its own axis.
* `backoff_windups` -- the strike posture with the wrist pitch backed off toward
  the side the blow comes from, so the swing ends in a wrist snap in the strike's
  own plane.
"""

from __future__ import annotations

import numpy as np

from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.ik import StrikePosture
from shunjun_drake.planning.model import PlanningModel

#: Finite-difference step of the pull-back's Newton Jacobian [rad].
RETRACT_FD_STEP_RAD = 1e-6
#: Newton steps the pull-back may take.
RETRACT_NEWTON_STEPS = 12
#: The pull-back has converged when every residual is below this (m for the tip,
#: unit-vector components for the direction).
RETRACT_CONVERGED = 1e-6
#: ... and is accepted if every residual is below this (same units).
RETRACT_ACCEPTED = 1e-4
#: The wrist pitch is probed this far to find which way backs the tip off [rad].
BACKOFF_PROBE_RAD = 0.05
#: A backed-off wrist pitch keeps this far inside its joint limits [rad].
BACKOFF_LIMIT_MARGIN_RAD = 0.02
#: A back-off the limits shorten below this is no wind-up [rad].
MIN_BACKOFF_RAD = 0.2


def retract_windups(model: PlanningModel, posture: StrikePosture, retract_m: float) -> list:
    """The strike posture drawn back retract_m along the shinai, its direction kept.

    Newton steps on the square 5x5 system (tip position 3 + shinai direction 2)
    with the package's forward kinematics; [] if it does not converge in the limits.
    """
    if retract_m <= 0.0:
        return []
    robot = model.robot
    q = model.to_true(posture.q_servo)
    p, R = forward_kinematics(q, robot.lengths3_m)
    axis = R[5][:, 2]
    goal = p[5] - retract_m * axis
    basis = R[5][:, :2]                        # directions across the shinai

    def residuals(xs):
        pp, RR = forward_kinematics(xs, robot.lengths3_m)     # all configurations at once
        return np.concatenate([pp[:, 5] - goal, RR[:, 5, :, 2] @ basis], axis=1)

    def residual(x):
        return residuals(x[None])[0]

    x = q.copy()
    h = RETRACT_FD_STEP_RAD
    for _ in range(RETRACT_NEWTON_STEPS):
        rr = residuals(np.vstack([x, x + h * np.eye(5)]))
        r = rr[0]
        if np.abs(r).max() < RETRACT_CONVERGED:
            break
        J = (rr[1:] - r).T / h
        try:
            x = x - np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            return []
    w = model.to_servo(x)
    if np.abs(residual(x)).max() > RETRACT_ACCEPTED or np.any(w < robot.lower) or np.any(w > robot.upper):
        return []
    return [(f"retract{retract_m:g}", w)]


def backoff_windups(model: PlanningModel, posture: StrikePosture, backoffs) -> list:
    """Wind-ups that are the strike posture with the wrist pitch backed off [servo rad].

    The sign is the one that moves the tip toward the contact normal (the side the
    blow comes from); back-offs that leave the joint limits are shortened to them.
    """
    if not backoffs:
        return []
    robot = model.robot
    q = posture.q_servo
    p, R = forward_kinematics(model.to_true(q), robot.lengths3_m)
    normal = -R[5][:, 1]                        # the swing side (-y of the shinai)
    probe = q.copy()
    probe[4] += BACKOFF_PROBE_RAD
    p2, _ = forward_kinematics(model.to_true(probe), robot.lengths3_m)
    sign = 1.0 if (p2[5] - p[5]) @ normal > 0 else -1.0
    m = BACKOFF_LIMIT_MARGIN_RAD
    out = []
    for b in backoffs:
        w = q.copy()
        w[4] = float(np.clip(q[4] + sign * b, robot.lower[4] + m, robot.upper[4] - m))
        if abs(w[4] - q[4]) > MIN_BACKOFF_RAD:
            out.append((f"backoff{b:g}", w))
    return out
