"""Teach and replay (the seed's appendix): a person moves the free arm, the robot plays it back.

* :func:`record_motion` frees the chosen servos (the others hold where they
  are) and reads their positions at `rate_hz` (>= 50 Hz) while the arm is moved
  by hand: the ICS 3.6 position read (SC 5) where the servo answers it, else
  the free command's reply (ICS 3.5 servos report their position to it). At
  the end every servo holds where it was left.
* :func:`save_motion` / :func:`load_motion`: one NPZ file, written whole
  (atomic.py), never over an existing one without ``force``.
* :func:`plan_replay` makes the motion a plan like any other: the path from
  where the arm is through the taught samples, timed by toppra within the
  velocity and acceleration limits, certified against the joint limits
  (planning/certify.py) and checked for collisions (planning/collision.py);
  a motion that breaks a limit or collides is refused, naming the joint or
  pair and the time in the motion.
* :func:`play_on_bus` sends the timed plan to the servos and records their
  replies; :func:`replay_rms_deg` is how far the replay ran from the taught
  samples.
* :func:`with_taught_windup`: a taught posture as a technique's wind-up.
"""

import copy
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.atomic import atomic_path
from shunjun_drake.errors import ConfigError, JointLimitError, ModelFileError, ServoTimeoutError
from shunjun_drake.ics.bus import IcsBus
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.planning.certify import certify
from shunjun_drake.planning.collision import PathCollisionError, check_collisions
from shunjun_drake.planning.spline import HermiteSpline
from shunjun_drake.planning.timing import ToppraParametrizer
from shunjun_drake.planning.waypoints import WaypointSet
from shunjun_drake.robot import JOINT_NAMES, NUM_JOINTS, RobotParams

log = logging.getLogger(__name__)

#: Samples closer than this to the last one kept are not knots of the replay's path [rad]
#: (the counts' staircase of a slow hand would give the path kinks).
MIN_STEP_RAD = 0.01
#: Shortest lead-in from where the arm is to the motion's first sample, in path time [s].
MIN_LEAD_S = 0.25
#: Lowest recording rate the teach accepts [Hz].
MIN_RATE_HZ = 50.0
#: The NPZ file's format version.
FORMAT_VERSION = 1


@dataclass
class TaughtMotion:
    """A motion recorded by hand: servo angles [rad] (N, 5) at times [s] from its start."""
    name: str
    times_s: np.ndarray
    positions_rad: np.ndarray
    joints: list                    # the joints that were free (moved by hand)
    read: str = ""                  # how the positions were read ("ics36", "free_reply")

    @property
    def rate_hz(self) -> float:
        return (len(self.times_s) - 1) / float(self.times_s[-1] - self.times_s[0])


def record_motion(bus: IcsBus, config: IcsServos, name: str, *, duration_s: float,
                  joints=tuple(range(NUM_JOINTS)), rate_hz: float = MIN_RATE_HZ,
                  clock=time.perf_counter, sleep=time.sleep) -> TaughtMotion:
    """Free `joints`, read the arm at `rate_hz` for `duration_s` while it is moved by hand.

    Raises:
        ConfigError: a rate below 50 Hz, an unknown joint, or a duration <= 0.
    """
    if rate_hz < MIN_RATE_HZ or not math.isfinite(rate_hz):
        raise ConfigError(f"teach rate {rate_hz} Hz: at least {MIN_RATE_HZ:g} Hz")
    if not duration_s > 0:
        raise ConfigError(f"teach duration {duration_s} s: must be > 0")
    joints = sorted(set(joints))
    if not joints or any(not 0 <= j < NUM_JOINTS for j in joints):
        raise ConfigError(f"teach joints {joints}: choose among 0..{NUM_JOINTS - 1} "
                          f"({', '.join(JOINT_NAMES)})")
    maps, ids = config.joint_maps(), list(config.ids)
    counts = [0] * NUM_JOINTS
    for j in range(NUM_JOINTS):
        counts[j] = bus.free(ids[j]) if j in joints else bus.capture_and_hold(ids[j])
    try:           # an ICS 3.6 servo answers the position read; a 3.5 one stays silent
        bus.read_position(ids[joints[0]])
        read, how = (lambda sid: bus.read_position(sid)), "ics36"
    except ServoTimeoutError:
        read, how = (lambda sid: bus.free(sid)), "free_reply"
    times, rows = [], []
    t0 = clock()
    k = 0
    while True:
        now = clock() - t0
        if now > duration_s:
            break
        for j in joints:
            counts[j] = read(ids[j])
        times.append(clock() - t0)
        rows.append([maps[j].to_rad(counts[j]) for j in range(NUM_JOINTS)])
        k += 1
        sleep(max(0.0, k / rate_hz - (clock() - t0)))
    for j in joints:          # hold where the hand left the arm
        bus.capture_and_hold(ids[j])
    motion = TaughtMotion(name, np.array(times), np.array(rows), joints, how)
    if len(times) < 2:
        raise ConfigError(f"teach: {len(times)} sample(s) in {duration_s} s; record longer")
    log.info("taught %r: %d samples at %.1f Hz (%s)", name, len(times), motion.rate_hz, how)
    return motion


def save_motion(motion: TaughtMotion, path, *, force: bool = False) -> Path:
    """Write the motion to `path` (.npz), whole; an existing file only with `force`."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ConfigError(f"{path}: a taught motion is saved as .npz")
    if path.exists() and not force:
        raise ConfigError(f"{path} exists (a motion taught before); choose another name or "
                          f"replace it with --force")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, version=FORMAT_VERSION, name=motion.name, times_s=motion.times_s,
                     positions_rad=motion.positions_rad, joints=np.array(motion.joints),
                     read=motion.read)
    return path


def load_motion(path) -> TaughtMotion:
    """A taught motion from its .npz, checked (shapes, finite values, times increasing)."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no taught motion there; record one with "
                             f"`shunjun teach record NAME`")
    try:
        with np.load(path, allow_pickle=False) as z:
            version = int(z["version"])
            m = TaughtMotion(str(z["name"]), np.asarray(z["times_s"], float),
                             np.asarray(z["positions_rad"], float),
                             [int(j) for j in z["joints"]], str(z["read"]))
    except (KeyError, ValueError, OSError) as e:
        raise ConfigError(f"{path}: not a taught motion ({e})") from e
    if version != FORMAT_VERSION:
        raise ConfigError(f"{path}: format version {version}, this program reads "
                          f"{FORMAT_VERSION}")
    n = len(m.times_s)
    if n < 2 or m.positions_rad.shape != (n, NUM_JOINTS):
        raise ConfigError(f"{path}: expected (N >= 2) times and (N, {NUM_JOINTS}) positions, "
                          f"got {m.times_s.shape} and {m.positions_rad.shape}")
    if not (np.isfinite(m.times_s).all() and np.isfinite(m.positions_rad).all()):
        raise ConfigError(f"{path}: NaN or infinite values")
    if (np.diff(m.times_s) <= 0).any():
        raise ConfigError(f"{path}: the times do not increase")
    return m


def _check_limits(motion: TaughtMotion, robot: RobotParams) -> None:
    q = motion.positions_rad
    for j in range(NUM_JOINTS):
        lo, hi = robot.lower[j], robot.upper[j]
        bad = np.flatnonzero((q[:, j] < lo) | (q[:, j] > hi))
        if len(bad):
            i = bad[0]
            raise JointLimitError(
                f"taught motion {motion.name!r} leaves the limits of joint `{JOINT_NAMES[j]}` "
                f"at {motion.times_s[i]:.2f} s: {math.degrees(q[i, j]):.1f} deg outside "
                f"[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg; refused -- teach it "
                f"again within the limits")


def replay_path(motion: TaughtMotion, start_rad, velocity_limit) -> PiecewisePolynomial:
    """The geometric path from `start_rad` through the taught samples: a C2 cubic spline
    (the accelerations toppra bounds at its gridpoints do not jump between them), at rest
    at both ends, parametrised by the motion's own time (the hand's
    speed is smooth; toppra then retimes it within the limits). The way from `start_rad`
    to the first sample takes twice what the slowest joint needs at its limit (at least
    MIN_LEAD_S)."""
    q, t = motion.positions_rad, motion.times_s - motion.times_s[0]
    keep = [0]
    for i in range(1, len(q)):
        if np.abs(q[i] - q[keep[-1]]).max() >= MIN_STEP_RAD:
            keep.append(i)
    if keep[-1] != len(q) - 1 and np.abs(q[-1] - q[keep[-1]]).max() > 0:
        keep.append(len(q) - 1)
    q, t = q[keep], t[keep]
    start = np.asarray(start_rad, float)
    if np.abs(q[0] - start).max() < MIN_STEP_RAD:       # it starts where the arm is
        q = np.vstack([start, q[1:]])
    else:
        lead = max(MIN_LEAD_S, 2.0 * float(np.max(np.abs(q[0] - start) / velocity_limit)))
        q, t = np.vstack([start, q]), np.r_[0.0, t + lead]
    if len(q) < 2:
        raise ConfigError(f"taught motion {motion.name!r} does not move (and starts where the "
                          f"arm is); nothing to replay")
    zero = np.zeros((NUM_JOINTS, 1))
    return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(t, q.T, zero, zero)


def plan_replay(motion: TaughtMotion, model, start_rad, *, limit_fraction: float = 0.999,
                ) -> HermiteSpline:
    """The motion as a timed, certified plan from `start_rad` [servo rad].

    Args:
        model: the PlanningModel (its robot's limits, its scene for the collision check).

    Raises:
        JointLimitError: the motion leaves a joint's limits (named, with its time).
        PathCollisionError: it would touch something (the pair and the motion time named).
    """
    robot = model.robot
    _check_limits(motion, robot)
    v, a = robot.velocity_limit, robot.acceleration_limit
    path = replay_path(motion, start_rad, v)
    grid = max(ToppraParametrizer.gridpoints, 4 * len(path.get_segment_times()))
    timed = ToppraParametrizer(gridpoints=grid).parametrize(path, v * limit_fraction,
                                                             a * limit_fraction)
    traj, _ = certify(timed, robot.lower, robot.upper, v, a)
    true = HermiteSpline.from_trajectory(traj).offset(robot.offsets)
    try:
        check_collisions(model, true, None)
    except PathCollisionError as e:
        raise PathCollisionError(f"taught motion {motion.name!r} refused: {e}") from e
    return HermiteSpline.from_trajectory(traj)


def play_on_bus(bus: IcsBus, config: IcsServos, traj, *, period_s: float = 0.01,
                clock=time.perf_counter, sleep=time.sleep) -> tuple[np.ndarray, np.ndarray]:
    """Send the plan to the servos every `period_s` in real time; (times, measured (M, 5))."""
    maps, ids = config.joint_maps(), list(config.ids)
    T = traj.end_time()
    times, rows = [], []
    t0 = clock()
    k = 0
    while True:
        t = min(clock() - t0, T)
        q = traj.value(t).ravel()
        rows.append([maps[j].to_rad(bus.set_position(ids[j], maps[j].to_ics(q[j])))
                     for j in range(NUM_JOINTS)])
        times.append(t)
        if t >= T:
            break
        k += 1
        sleep(max(0.0, k * period_s - (clock() - t0)))
    return np.array(times), np.array(rows)


def replay_rms_deg(taught_rad: np.ndarray, replayed_rad: np.ndarray) -> float:
    """RMS [deg] over the taught samples and joints of the difference to the nearest replayed
    posture (the replay's timing is its own: the path is compared, not the clock)."""
    d = taught_rad[:, None, :] - replayed_rad[None, :, :]
    nearest = np.argmin(np.linalg.norm(d, axis=2), axis=1)
    err = taught_rad - replayed_rad[nearest]
    return float(np.degrees(np.sqrt(np.mean(err ** 2))))


def with_taught_windup(waypoints: WaypointSet, name: str, posture_rad, technique: str,
                       side: str, robot: RobotParams) -> WaypointSet:
    """A copy of `waypoints` whose `technique` winds up first through the taught posture."""
    out = copy.deepcopy(waypoints)
    out.postures[name] = [float(x) for x in posture_rad]
    tw = out.techniques.get(technique)
    if tw is None or side not in tw.windup:
        raise ConfigError(f"{technique} has no side {side!r} in the waypoints; sides: "
                          f"{sorted(tw.windup) if tw else []}")
    tw.windup[side] = [name] + [w for w in tw.windup[side] if w != name]
    return out.validate(robot)
