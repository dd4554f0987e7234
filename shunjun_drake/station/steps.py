"""Step responses of the simulated servos: what the SimServos station's joints really do.

`step_response` commands one joint a step from a posture and records the plant's
joint angle and speed every plant step; `measure_joint` reads the peak speed and
the acceleration and deceleration the joint achieved (the slope of its speed
between `RAMP_LO` and `RAMP_HI` of the peak) from a step each way. The planner's
limits (robot.py, `acceleration_limit_rad_s2`) were set from these figures
(`benchmarks/servo_steps.py` prints them).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.robot import JOINT_NAMES, NUM_JOINTS
from shunjun_drake.station.playback import station_playing
from shunjun_drake.station.scenario import Scenario

#: The speed's slope is read between these fractions of the peak speed.
RAMP_LO = 0.2
RAMP_HI = 0.8
#: Settling time recorded after the step's ideal arrival [s].
SETTLE_S = 0.25


@dataclass
class StepResponse:
    """One joint's step: times [s], true angle [rad] and speed [rad/s] of the plant."""
    joint: int
    step_rad: float
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray

    def figures(self) -> tuple[float, float, float]:
        """(peak speed [rad/s], acceleration [rad/s^2], deceleration [rad/s^2]): the
        mean slope of |v| between RAMP_LO and RAMP_HI of its peak, rising and falling."""
        s = np.abs(self.v)
        k = int(np.argmax(s))
        peak = float(s[k])

        def slope(t, v):
            inside = (v >= RAMP_LO * peak) & (v <= RAMP_HI * peak)
            t, v = t[inside], v[inside]
            return float(abs(np.polyfit(t, v, 1)[0])) if len(t) >= 2 else float("nan")

        up = slope(self.t[:k + 1], s[:k + 1])
        down_end = k + int(np.argmax(s[k:] < RAMP_LO * peak * 0.5)) + 1
        down = slope(self.t[k:down_end], s[k:down_end])
        return peak, up, down


def step_response(scenario: Scenario, joint: int, step_rad: float, *,
                  start_rad=None, duration_s: float | None = None) -> StepResponse:
    """Command `joint` a step of step_rad from start_rad (servo angles; default the
    scenario's initial posture) at t = 0 and record the plant's response."""
    scenario = copy.deepcopy(scenario)
    q0 = np.asarray(start_rad if start_rad is not None else scenario.initial_position_rad, float)
    scenario.initial_position_rad = q0.tolist()
    q1 = q0.copy()
    q1[joint] += step_rad
    dt = scenario.servos.time_step_s
    T = duration_s or (abs(step_rad) / 2.0 + SETTLE_S + 0.1)
    traj = PiecewisePolynomial.ZeroOrderHold([0.0, dt, T], np.stack([q1, q1, q1], axis=1))
    diagram, station = station_playing(scenario, traj)
    simulator = Simulator(diagram)
    ctx = simulator.get_mutable_context()
    sctx = station.GetMyContextFromRoot(ctx)
    port = station.GetOutputPort("plant_state")
    ts, qs, vs = [], [], []
    simulator.Initialize()
    t = 0.0
    while t < T - 1e-9:
        t = min(t + dt, T)
        simulator.AdvanceTo(t)
        x = port.Eval(sctx)
        ts.append(t)
        qs.append(x[joint])
        vs.append(x[NUM_JOINTS + joint])
    return StepResponse(joint, step_rad, np.array(ts), np.array(qs), np.array(vs))


def measure_joint(scenario: Scenario, joint: int, step_rad: float, start_rad=None) -> dict:
    """A joint's step each way from start_rad: peak speed and the smaller acceleration
    and deceleration of the two (gravity helps one way and not the other)."""
    out = dict(joint=JOINT_NAMES[joint])
    speeds, accs = [], []
    for sign in (1.0, -1.0):
        peak, up, down = step_response(scenario, joint, sign * step_rad,
                                       start_rad=start_rad).figures()
        speeds.append(peak)
        accs += [up, down]
    out.update(peak_speed_rad_s=min(speeds), acceleration_rad_s2=min(accs),
               acceleration_max_rad_s2=max(accs))
    return out
