"""What a position servo does with a command: dead time, then a speed- and acceleration-limited run.

A KONDO servo (and the model of it here) takes a target angle, acts on it after a
response delay (the bus transaction and the servo's own control period), and runs
toward it time-optimally: it speeds up at most at its acceleration limit, runs at most at
its speed limit, and brakes at the same acceleration so as to stop on the target. The
ICS emulator moves its servos by :func:`advance` (exact in continuous time, between any
two bus transactions), and the servo identification fits the same model
(:func:`response`) to what the servos report, so that it can be tested against known
values. :class:`ServoDynamics` holds the per-joint values (range-checked like every
config).
"""

import math
from dataclasses import dataclass, field

import numpy as np

from shunjun_drake.config import check, spec
from shunjun_drake.robot import PER_JOINT

#: servos.md section 2: no-load speed per joint at ICS speed 127 [rad/s].
RATED_SPEED_RAD_S = (4.76, 6.16, 6.16, 6.54, 6.54)


@dataclass
class ServoDynamics:
    """Per-joint speed limit, acceleration limit and response delay of five servos.

    The ranges bound a hobby servo: up to 50 rad/s, up to 1e5 rad/s^2 (or .inf:
    full speed at once), a delay up to 0.2 s (longer is a broken bus, not a servo).
    """
    # Speed at ICS speed parameter 127 [rad/s] (servos.md section 2: the rated no-load speed).
    speed_rad_s: list[float] = field(default_factory=lambda: list(RATED_SPEED_RAD_S),
                                     metadata=spec(1e-3, 50.0, "rad/s", **PER_JOINT))
    # Acceleration limit [rad/s^2]; .inf: the speed changes at once.
    acceleration_rad_s2: list[float] = field(
        default_factory=lambda: [math.inf] * 5,
        metadata=spec(1.0, math.inf, "rad/s^2", finite=False, **PER_JOINT))
    # Dead time from a position command to the servo acting on it [s].
    delay_s: list[float] = field(default_factory=lambda: [0.0] * 5,
                                 metadata=spec(0.0, 0.2, "s", **PER_JOINT))

    def validate(self, source: str = "ServoDynamics") -> "ServoDynamics":
        """Raise ConfigError naming the first bad field; return self."""
        return check(self, source, fix="Fix it in the servo dynamics YAML.")


def _phase(x: float, v: float, s: float, a: float, t: float) -> tuple[float, float]:
    """Position and velocity after t [s] at acceleration a, in the frame of direction s."""
    return x + s * (s * v * t + 0.5 * a * t * t), s * (s * v + a * t)


def advance(x: float, v: float, target: float, vmax: float, amax: float,
            dt: float) -> tuple[float, float]:
    """The servo's (position, velocity) after dt [s] of running toward a fixed target.

    Exact in continuous time: phases of full acceleration, cruise at vmax and braking
    at amax along the curve v = sqrt(2 amax |error|) that stops on the target; a state
    above that curve (the target moved closer than the stopping distance) brakes fully,
    overshoots and comes back. amax = inf moves at vmax at once and stops dead.
    """
    if dt <= 0.0:
        return x, v
    if math.isinf(amax):
        e = target - x
        step = vmax * dt
        return (target, 0.0) if abs(e) <= step else (x + math.copysign(step, e),
                                                      math.copysign(vmax, e))
    a = amax
    left = dt
    for _ in range(16):  # at most five phases in practice
        if left <= 0.0:
            break
        e = target - x
        if e == 0.0 and v == 0.0:
            break
        s = 1.0 if e > 0.0 or (e == 0.0 and v < 0.0) else -1.0
        E, V = s * e, s * v          # in the frame where the target lies ahead
        curve2 = 2.0 * a * E         # squared speed of the braking curve here
        tol = 1e-9 * max(V * V, curve2, 1e-12)
        if V > 0.0 and V * V > curve2 + tol:
            # too fast to stop on the target: brake fully until at rest (past it)
            t = min(left, V / a)
            x, v = _phase(x, v, s, -a, t)
        elif V > vmax * (1.0 + 1e-12):
            t = min(left, (V - vmax) / a)       # above the speed limit: slow down to it
            x, v = _phase(x, v, s, -a, t)
        elif V > 0.0 and abs(V * V - curve2) <= tol:
            t = V / a                           # on the braking curve: stop on the target
            if left >= t:
                return target, 0.0
            x, v = _phase(x, v, s, -a, left)
            t = left
        elif V >= vmax * (1.0 - 1e-12):
            t = min(left, (E - vmax * vmax / (2.0 * a)) / vmax)   # cruise to the curve
            x, v = x + s * vmax * t, s * vmax
        else:
            t_vmax = (vmax - V) / a
            t_curve = (math.sqrt(0.5 * (V * V + curve2)) - V) / a
            t = min(left, t_vmax, t_curve)
            x, v = _phase(x, v, s, a, t)
            if t == t_curve:  # land exactly on the curve (rounding would call it above)
                v = s * math.sqrt(max(0.0, 2.0 * a * s * (target - x)))
            elif t == t_vmax:
                v = s * vmax
        left -= t
    return x, v


def response(sample_t, command_t, command_q, x0: float, vmax: float, amax: float,
             delay_s: float, v0: float = 0.0) -> np.ndarray:
    """Positions at `sample_t` of a servo starting at (x0, v0) at sample_t[0] and given the
    position commands `command_q` at `command_t` (each acted on delay_s later; the command
    in force at sample_t[0] is the last one acted on by then)."""
    ts = np.asarray(sample_t, float)
    tc = np.asarray(command_t, float) + delay_s
    qc = np.asarray(command_q, float)
    out = np.empty(len(ts))
    k = int(np.searchsorted(tc, ts[0], side="right"))
    target = qc[k - 1] if k else x0
    x, v, t = float(x0), float(v0), float(ts[0])
    tc_list, qc_list, n = tc.tolist(), qc.tolist(), len(tc)
    for i, ti in enumerate(ts.tolist()):
        while k < n and tc_list[k] <= ti:
            x, v = advance(x, v, target, vmax, amax, tc_list[k] - t)
            t, target = tc_list[k], qc_list[k]
            k += 1
        x, v = advance(x, v, target, vmax, amax, ti - t)
        t = ti
        out[i] = x
    return out
