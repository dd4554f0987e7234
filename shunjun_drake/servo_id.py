"""Servo identification: the moves that probe each joint's servo, and the fit of its model.

Each joint in turn, the others held at home (chudan), runs a large step out and
back, a small step out and back (it never reaches full speed: the acceleration
shows), and a ramp out and back at half the robot's velocity limit (the lag
behind it is the delay), all toward the side of home with the more room and
within the joint limits less a margin. :func:`fit_joint` fits the servo model of
servo_model (dead time, then a time-optimal run at the speed and acceleration
limits) to the commands sent and the positions read back, by
``scipy.optimize.least_squares`` from a few starting delays; a constant
reading offset (a servo holding against gravity) is fitted along. The results
go into the robot's parameters with their provenance
(:func:`identified_robot`), where the planner reads its limits.

Bad requests (an unknown joint, an amplitude the limits do not leave room for)
are refused by :func:`plan_experiment`, before anything moves.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from shunjun_drake.config import Spec
from shunjun_drake.errors import CalibrationError, ConfigError, JointLimitError
from shunjun_drake.robot import (
    JOINT_NAMES,
    NUM_JOINTS,
    JointServoFit,
    RobotParams,
    ServoIdentification,
)
from shunjun_drake.servo_model import response

log = logging.getLogger(__name__)

#: Distance kept from each joint limit [rad].
LIMIT_MARGIN_RAD = 0.05
#: Smallest amplitude that shows a speed limit [rad].
MIN_AMPLITUDE_RAD = 0.1
#: What the fit is, for the provenance.
METHOD = ("per joint, the others held at home: steps of the amplitude and a quarter of it, "
          "out and back, and a ramp at half the velocity limit; least squares of a dead "
          "time then a time-optimal speed- and acceleration-limited run (servo_model) to "
          "the positions read back")

_SPEC = {f.name: f.metadata["spec"] for f in JointServoFit.__dataclass_fields__.values()
         if "spec" in f.metadata}


@dataclass
class Segment:
    """One joint's command from t0 to t1 [s]: q0 to q1, linearly (a hold when equal)."""
    t0: float
    t1: float
    q0: float
    q1: float


@dataclass
class Experiment:
    """The identification's command schedule: each joint's window, home elsewhere."""
    home_rad: np.ndarray
    joints: list[int]
    amplitude_rad: float
    #: joint index -> its segments (absolute times)
    segments: dict[int, list[Segment]] = field(default_factory=dict)
    #: joint index -> (start, end) of its window [s]
    windows: dict[int, tuple[float, float]] = field(default_factory=dict)
    duration_s: float = 0.0

    def value(self, t: float) -> np.ndarray:
        """The 5 commanded servo angles at time t [s]."""
        q = self.home_rad.copy()
        for j, segs in self.segments.items():
            for s in segs:
                if s.t0 <= t < s.t1:
                    q[j] = s.q0 + (s.q1 - s.q0) * (t - s.t0) / (s.t1 - s.t0)
                    break
        return q

    def extremes(self) -> tuple[np.ndarray, np.ndarray]:
        """The lowest and highest command of each joint over the whole schedule."""
        lo, hi = self.home_rad.copy(), self.home_rad.copy()
        for j, segs in self.segments.items():
            for s in segs:
                lo[j] = min(lo[j], s.q0, s.q1)
                hi[j] = max(hi[j], s.q0, s.q1)
        return lo, hi


def joint_indices(names) -> list[int]:
    """Joint names (or all, for None) to indices; an unknown name is a ConfigError."""
    if names is None:
        return list(range(NUM_JOINTS))
    out = []
    for name in names:
        if name not in JOINT_NAMES:
            raise ConfigError(f"unknown joint {name!r}; the joints are {', '.join(JOINT_NAMES)}")
        if JOINT_NAMES.index(name) not in out:
            out.append(JOINT_NAMES.index(name))
    if not out:
        raise ConfigError(f"no joint to identify; name some of {', '.join(JOINT_NAMES)}")
    return out


def plan_experiment(robot: RobotParams, home_rad, *, joints=None, amplitude_rad: float = 0.5,
                    start_s: float = 0.5) -> Experiment:
    """The schedule for `joints` (names; None: all) about `home_rad` (servo angles),
    starting at `start_s` [s] (after the servos' soft start).

    Raises ConfigError for an unknown joint and JointLimitError when home is outside the
    limits or neither side of it leaves room for the amplitude (both name the joint and
    what would fit).
    """
    idx = joint_indices(joints)
    home = np.asarray(home_rad, float).copy()
    robot.check_command(home, "identification home posture")
    if not (math.isfinite(amplitude_rad) and amplitude_rad >= MIN_AMPLITUDE_RAD):
        raise JointLimitError(f"amplitude {amplitude_rad} rad is too small to show a speed "
                              f"limit; give at least {MIN_AMPLITUDE_RAD} rad")
    exp = Experiment(home, idx, float(amplitude_rad))
    t = float(start_s)
    for j in idx:
        lo, hi = robot.lower[j] + LIMIT_MARGIN_RAD, robot.upper[j] - LIMIT_MARGIN_RAD
        room_up, room_down = hi - home[j], home[j] - lo
        if max(room_up, room_down) < amplitude_rad:
            raise JointLimitError(
                f"joint `{JOINT_NAMES[j]}`: amplitude {amplitude_rad:.3f} rad from home "
                f"{home[j]:.3f} rad leaves its limits [{robot.lower[j]:.3f}, "
                f"{robot.upper[j]:.3f}] rad (less a {LIMIT_MARGIN_RAD} rad margin); at most "
                f"{max(room_up, room_down, 0.0):.3f} rad fits: pass a smaller amplitude")
        sign = 1.0 if room_up >= room_down else -1.0
        c, far, near = home[j], home[j] + sign * amplitude_rad, home[j] + sign * amplitude_rad / 4
        v = 0.5 * robot.velocity_limit[j]
        hold = 2.0 * amplitude_rad / robot.velocity_limit[j] + 0.3
        ramp = amplitude_rad / v
        plan = [(0.2, c, c), (hold, far, far), (hold, c, c), (0.3, near, near), (0.3, c, c),
                (ramp, c, far), (0.3, far, far), (ramp, far, c), (0.3, c, c)]
        segs, t0 = [], t
        for d, q0, q1 in plan:
            segs.append(Segment(t, t + d, q0, q1))
            t += d
        exp.segments[j] = segs
        exp.windows[j] = (t0, t)
    exp.duration_s = t + 0.2
    cmd_lo, cmd_hi = exp.extremes()
    robot.check_command(cmd_lo, "identification schedule (lowest)")
    robot.check_command(cmd_hi, "identification schedule (highest)")
    return exp


@dataclass
class Log:
    """What was sent and read during an experiment: per sample, all joints.

    ``t`` [s] (n): the updates (the schedule's time), each sending ``commanded`` and
    reading ``measured`` [rad] (n, 5); ``fresh`` (n, 5) bool: the reading came at that
    update (a servo that did not answer leaves it False); ``servo_t`` [s] (n, 5): when
    each transaction happened by the clock the servos move by (None: ``t``; on hardware
    the wall clock, which a loop that falls behind real time leaves behind ``t``);
    ``measured_lag_s``: how much later than its update a reading's position was (a
    discrete plant's update computes the next step's state).
    """
    t: np.ndarray
    commanded: np.ndarray
    measured: np.ndarray
    fresh: np.ndarray
    servo_t: np.ndarray | None = None
    measured_lag_s: float = 0.0

    def times(self, j: int) -> np.ndarray:
        """Joint j's transaction times by the servos' clock [s]."""
        return self.t if self.servo_t is None else self.servo_t[:, j]


def _bounded(name: str, value: float) -> float:
    s: Spec = _SPEC[name]
    return float(min(max(value, s.lo), s.hi))


def fit_joint(log: Log, j: int, window: tuple[float, float], *, speed_guess: float,
              acceleration_guess: float, servo_id: int = -1,
              amplitude_rad: float | None = None) -> JointServoFit:
    """Fit joint j's speed, acceleration and delay to `log` within `window` [s].

    The servo is taken at rest at home when the window starts; every command sent
    from a little before the window on is used. Raises CalibrationError when the joint
    did not move, the fit does not converge, or (given the step's `amplitude_rad`) the
    step was too short to show the speed limit: at the fitted values the servo would
    spend less than a tenth of it at full speed.
    """
    t0, t1 = window
    sel = (log.t >= t0) & (log.t <= t1) & log.fresh[:, j]
    tj = log.times(j)
    ts, qm = tj[sel] + log.measured_lag_s, log.measured[sel, j]
    csel = (log.t >= t0 - 0.25) & (log.t <= t1) & log.fresh[:, j]
    tc, qc = tj[csel], log.commanded[csel, j]
    if len(ts) < 20 or np.ptp(qm) < 0.5 * MIN_AMPLITUDE_RAD:
        raise CalibrationError(
            f"joint `{JOINT_NAMES[j]}` (servo {servo_id}): {len(ts)} readings spanning "
            f"{np.ptp(qm) if len(qm) else 0.0:.3f} rad: the servo did not follow the moves; "
            f"check that it is powered, answering and free to move")
    home = float(qc[0])

    def residuals(p):
        vmax, log_a, delay, bias, droop = p
        x = response(ts, tc, qc, home, vmax, math.exp(log_a), delay)
        return x + bias + droop * (x - home) - qm

    lo = [1e-2, math.log(1.0), 0.0, -0.05, -0.2]
    hi = [100.0, math.log(1e5), 0.2, 0.05, 0.2]
    best = None
    for delay0 in (0.0, 0.03, 0.08):
        p0 = [min(max(speed_guess, 0.1), 50.0), math.log(min(max(acceleration_guess, 2.0), 5e4)),
              delay0, float(qm[0]) - home, 0.0]
        r = least_squares(residuals, p0, bounds=(lo, hi), x_scale=[1.0, 0.5, 0.01, 0.001, 0.01],
                          diff_step=[1e-4, 1e-4, 1e-3, 1e-3, 1e-3])
        if best is None or r.cost < best.cost:
            best = r
    if best is None or not best.success:
        raise CalibrationError(f"joint `{JOINT_NAMES[j]}`: the fit did not converge "
                               f"({best.message if best is not None else 'no start'})")
    vmax, log_a, delay, _, _ = best.x
    res = best.fun
    if amplitude_rad is not None and vmax * vmax / math.exp(log_a) > 0.9 * amplitude_rad:
        raise CalibrationError(
            f"joint `{JOINT_NAMES[j]}`: a step of {amplitude_rad:.3f} rad is too short to show "
            f"its speed limit (at the fitted {vmax:.2f} rad/s and {math.exp(log_a):.0f} rad/s^2 "
            f"it would spend {vmax * vmax / math.exp(log_a):.3f} rad speeding up and braking); "
            f"pass a larger amplitude (at least "
            f"{max(2.5 * vmax * vmax / math.exp(log_a), 1.5 * amplitude_rad):.2f} rad)")
    return JointServoFit(
        joint=JOINT_NAMES[j], servo_id=int(servo_id), speed_rad_s=_bounded("speed_rad_s", vmax),
        acceleration_rad_s2=_bounded("acceleration_rad_s2", math.exp(log_a)),
        delay_s=_bounded("delay_s", delay),
        rms_residual_rad=float(np.sqrt(np.mean(res ** 2))),
        max_residual_rad=float(np.max(np.abs(res))), samples=int(len(ts)))


def fit_experiment(exp: Experiment, log: Log, robot: RobotParams,
                   servo_ids=None) -> list[JointServoFit]:
    """fit_joint for every joint of the experiment (guesses from robot's limits)."""
    ids = list(servo_ids) if servo_ids is not None else [-1] * NUM_JOINTS
    return [fit_joint(log, j, exp.windows[j], speed_guess=robot.velocity_limit[j],
                      acceleration_guess=robot.acceleration_limit[j], servo_id=ids[j],
                      amplitude_rad=exp.amplitude_rad)
            for j in exp.joints]


def identified_robot(robot: RobotParams, fits: list[JointServoFit],
                     provenance: ServoIdentification) -> RobotParams:
    """`robot` with each identified joint's speed, acceleration and delay as its limits
    (kept within RobotParams' bounds) and `provenance` (holding `fits`) recorded."""
    v, a, d = (list(robot.velocity_limit_rad_s), list(robot.acceleration_limit_rad_s2),
               list(robot.servo_delay_s))
    spec_v = RobotParams.__dataclass_fields__["velocity_limit_rad_s"].metadata["spec"]
    spec_a = RobotParams.__dataclass_fields__["acceleration_limit_rad_s2"].metadata["spec"]
    for f in fits:
        j = JOINT_NAMES.index(f.joint)
        v[j] = min(max(f.speed_rad_s, spec_v.lo), spec_v.hi)
        a[j] = min(max(f.acceleration_rad_s2, spec_a.lo), spec_a.hi)
        if a[j] != f.acceleration_rad_s2 or v[j] != f.speed_rad_s:
            log.warning("joint `%s`: the identified %.3g rad/s and %.3g rad/s^2 are kept within "
                        "the robot's bounds as %.3g rad/s and %.3g rad/s^2 (the provenance "
                        "keeps what was found)", f.joint, f.speed_rad_s,
                        f.acceleration_rad_s2, v[j], a[j])
        d[j] = f.delay_s
    provenance.joints = list(fits)
    return robot.replace(velocity_limit_rad_s=v, acceleration_limit_rad_s2=a, servo_delay_s=d,
                         servo_identification=provenance)
