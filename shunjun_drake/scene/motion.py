"""An opponent that moves: its model on joints, and seeded motion profiles that drive them.

In simulation the opponent (any family member) stands on a planar base -- two
prismatic joints along O's x (toward us: advance and retreat) and y (sway)
and a revolute about z (turning) -- and holds its guard (forearm, kote,
tsuba, shinai) on a revolute about O's y through its shoulder (guard up and
down). PD actuators on the four joints follow an :class:`OpponentMotion`
profile, sampled by :func:`motion_samples`:

* ``still``: no motion (the opponent welded as before);
* ``sway``: side to side, a sine of 0.7-1 ``amplitude_m`` each way whose peak
  speed is the speed (seeded amplitude and phase);
* ``advance``: toward us and back, the same way;
* ``guard``: the guard raised and lowered, ``guard_deg`` each way, the same way;
* ``stops``: to random points of the sway/advance box, each reached with a
  hard stop (``acceleration_m_s2`` x 3) and held 0.2-0.8 s;
* ``mixed``: random points in x, y, yaw and guard, with holds now and then.

The motion's speed is the cruise speed of the moving point: the base's centre,
the kote through the guard's lever, the targets through the yaw's ([m/s]). The
same seed draws the same motion. The joints' names are MOTION_JOINTS; the
hit judge sees the moving opponent's real geometry (the plant's contacts), and
:func:`opponent_pose_terms` gives the truth of any target at any time.
"""


import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.tree import PdControllerGains
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.config import spec
from shunjun_drake.scene.parts import link_sdf

PROFILES = ("still", "sway", "advance", "guard", "stops", "mixed")
#: The opponent's joints, in the order of the motion's samples: x, y [m], yaw, guard [rad].
MOTION_JOINTS = ("opponent_x", "opponent_y", "opponent_yaw", "opponent_guard")
#: The parts the guard joint carries.
GUARD_PARTS = ("forearm", "kote", "tsuba", "shinai")
#: Levers that turn yaw and guard angles into target speeds [m/rad].
YAW_LEVER_M = 0.10
GUARD_LEVER_M = 0.12
#: PD gains of the four joints (N/m, N s/m for x, y; N m/rad, N m s/rad for yaw, guard).
_GAINS = ((3000.0, 120.0), (3000.0, 120.0), (60.0, 2.0), (60.0, 1.0))
_DT = 0.01


@dataclass
class OpponentMotion:
    """How the simulated opponent moves (scene/motion.py; the scenario's `opponent_motion`)."""
    # still | sway | advance | guard | stops | mixed (the module docstring).
    profile: str = field(default="still", metadata=spec(choices=PROFILES))
    # Cruise speed of the moving point (the rules' opponents: 5-30 cm/s) [m/s].
    speed_m_s: float = field(default=0.0, metadata=spec(0.0, 0.5, "m/s"))
    # How far the base goes each way from where it stands [m].
    amplitude_m: float = field(default=0.04, metadata=spec(0.0, 0.15, "m"))
    # How far it turns each way [deg], and how far the guard goes up and down [deg].
    yaw_deg: float = field(default=5.0, metadata=spec(0.0, 30.0, "deg"))
    guard_deg: float = field(default=10.0, metadata=spec(0.0, 40.0, "deg"))
    # How hard it changes pace [m/s^2] (a stop in "stops": three times this).
    acceleration_m_s2: float = field(default=2.0, metadata=spec(0.1, 20.0, "m/s^2"))
    # Seed of the motion's random draws.
    seed: int = field(default=0, metadata=spec(0, 2**32 - 1))
    # The motion is drawn this far ahead; after it the opponent stands where it got to [s].
    horizon_s: float = field(default=120.0, metadata=spec(1.0, 3600.0, "s"))

    @property
    def moving(self) -> bool:
        return self.profile != "still" and self.speed_m_s > 0


def _scales(m: OpponentMotion) -> np.ndarray:
    """Each joint's reach in metres of the moving point (x, y, yaw, guard)."""
    return np.array([m.amplitude_m, m.amplitude_m, math.radians(m.yaw_deg) * YAW_LEVER_M,
                     math.radians(m.guard_deg) * GUARD_LEVER_M])


_SWINGS = ("sway", "advance", "guard")
_AXES = {"sway": (1,), "advance": (0,), "guard": (3,), "stops": (0, 1), "mixed": (0, 1, 2, 3)}


def _waypoints(m: OpponentMotion, rng, n: int):
    """(point in metres of the moving point (4,), hold [s]) pairs of stops and mixed."""
    axes, reach = _AXES[m.profile], _scales(m)
    out = []
    for _ in range(n):
        p = np.zeros(4)
        for a in axes:
            p[a] = reach[a] * rng.uniform(-1.0, 1.0)
        hold = (rng.uniform(0.2, 0.8) if m.profile == "stops"
                else (rng.uniform(0.1, 0.5) if rng.uniform() < 0.3 else 0.0))
        out.append((p, hold))
    return out


def motion_samples(m: OpponentMotion, duration_s: float) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
    """(times (N,), joint positions (4, N), joint velocities (4, N)) of the motion over
    [0, duration_s]: a sine (sway, advance, guard), or the moving point chasing each
    waypoint at the cruise speed, changing pace at most at the acceleration (a stop's
    three times that). Every profile starts where the opponent stands."""
    n = int(math.ceil(duration_s / _DT)) + 1
    times = np.arange(n) * _DT
    p, v = np.zeros((4, n)), np.zeros((4, n))
    if not m.moving:
        return times, p, v
    rng = np.random.default_rng([0x0B0E, m.seed])
    lever = np.array([1.0, 1.0, YAW_LEVER_M, GUARD_LEVER_M])
    if m.profile in _SWINGS:       # a smooth sway: a sine whose peak speed is the speed
        axis = _AXES[m.profile][0]
        amp = _scales(m)[axis] * rng.uniform(0.7, 1.0)
        omega = m.speed_m_s / max(amp, 1e-9)
        phase = rng.uniform(0, 2 * math.pi)
        p[axis] = amp * (np.sin(omega * times + phase) - math.sin(phase))
        v[axis] = amp * omega * np.cos(omega * times + phase)
        return times, p / lever[:, None], v / lever[:, None]
    points = iter(_waypoints(m, rng, 10_000))
    target, hold = next(points)
    x, vel, held = np.zeros(4), np.zeros(4), 0.0
    a = m.acceleration_m_s2 * (3.0 if m.profile == "stops" else 1.0)
    for i in range(n):
        p[:, i], v[:, i] = x, vel
        d = target - x
        dist = float(np.linalg.norm(d))
        if dist < 1e-4 and np.linalg.norm(vel) < a * _DT:
            vel[:] = 0.0
            held += _DT
            if held >= hold:
                target, hold = next(points)
                held = 0.0
        else:
            want = d / max(dist, 1e-12) * min(m.speed_m_s, math.sqrt(2 * a * dist))
            dv = want - vel
            dvn = float(np.linalg.norm(dv))
            vel = vel + (dv if dvn <= a * _DT else dv * (a * _DT / dvn))
            step = vel * _DT
            x = target.copy() if np.linalg.norm(step) >= dist else x + step
    return times, p / lever[:, None], v / lever[:, None]


def motion_trajectory(m: OpponentMotion, duration_s: float) -> PiecewisePolynomial:
    """The four joints' positions over time (a cubic Hermite through the samples)."""
    times, q, v = motion_samples(m, duration_s)
    return PiecewisePolynomial.CubicHermite(times, q, v)


def guard_pivot_O(parts) -> np.ndarray:
    """The guard's shoulder: the forearm's back end in O [m]."""
    arm = next(p for p in parts if p.name == "forearm")
    length = arm.size[0] if arm.kind == "box" else arm.size[1]
    return np.array([arm.xyz[0] - length / 2, arm.xyz[1], arm.xyz[2]])


def _slide(name: str) -> str:
    return (f'<link name="{name}"><inertial><mass>0.5</mass><inertia><ixx>1e-3</ixx><ixy>0</ixy>'
            f'<ixz>0</ixz><iyy>1e-3</iyy><iyz>0</iyz><izz>1e-3</izz></inertia></inertial></link>')


def _joint(name: str, kind: str, parent: str, child: str, axis, pose=None) -> str:
    pose_xml = "" if pose is None else "<pose>{} {} {} 0 0 0</pose>".format(*pose)
    return (f'<joint name="{name}" type="{kind}">{pose_xml}<parent>{parent}</parent>'
            f'<child>{child}</child><axis><xyz>{axis}</xyz></axis></joint>')


def moving_opponent_sdf(model_name: str, parts, comment: str) -> str:
    """The opponent's parts on the four joints (body on the planar base, guard on its own)."""
    guard = [p for p in parts if p.name in GUARD_PARTS]
    body = [p for p in parts if p.name not in GUARD_PARTS]
    pivot = guard_pivot_O(parts)
    return (f'<?xml version="1.0"?>\n<!-- {comment}, on joints (scene/motion.py) -->\n'
            f'<sdf version="1.9"><model name="{model_name}">'
            + _slide("opponent_root") + _slide("opponent_slide_x") + _slide("opponent_slide_y")
            + link_sdf("opponent_body", body) + link_sdf("opponent_arm", guard)
            + _joint("opponent_x", "prismatic", "opponent_root", "opponent_slide_x", "1 0 0")
            + _joint("opponent_y", "prismatic", "opponent_slide_x", "opponent_slide_y", "0 1 0")
            + _joint("opponent_yaw", "revolute", "opponent_slide_y", "opponent_body", "0 0 1")
            + _joint("opponent_guard", "revolute", "opponent_body", "opponent_arm", "0 1 0",
                     tuple(round(float(c), 6) for c in pivot))
            + "</model></sdf>\n")


def add_motion_actuators(plant, instance) -> None:
    """PD gains on the four joints' actuators (the parser made one per joint: SDFormat's
    effort is unlimited); set before Finalize. Their desired state comes from the
    plant's desired-state port of `instance` (motion_trajectory's)."""
    for name, (kp, kd) in zip(MOTION_JOINTS, _GAINS):
        plant.GetJointActuatorByName(name, instance).set_controller_gains(
            PdControllerGains(p=kp, d=kd))


def opponent_pose_terms(q, parts) -> tuple[RigidTransform, RigidTransform]:
    """(X_O'O_body, X_O'O_guard): where the body's and the guard's parts are, in the
    standing frame O, at joint positions q = (x, y, yaw, guard) (the truth of a moving
    target: X @ p_O)."""
    x, y, yaw, guard = (float(v) for v in q)
    X_body = RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, 0.0])
    pivot = guard_pivot_O(parts)
    X_pivot = RigidTransform(pivot)
    X_guard = X_body @ X_pivot @ RigidTransform(RotationMatrix.MakeYRotation(guard)) \
        @ X_pivot.inverse()
    return X_body, X_guard
