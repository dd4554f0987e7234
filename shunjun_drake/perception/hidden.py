"""The opponent's shinai where the camera cannot see it: the sticks from its kote that the
depth image does not rule out.

A guard held low points the shinai forward and down from the kote, out of the bottom of
the image (family members 14, 18, 25 and 47 at their own placements: 0-7 of 21 samples
of the shinai in view, one not even its tsuba), and a do strike that sweeps below the
image meets it with our wrist or forearm: a foul no seen box could prevent. What is
known: the shinai leaves the kote at its front end (the end toward us), is at most
``reach_m`` long from there, and points toward us within ``cone_deg`` (a guard
threatens the opponent). Each stick of that fan (``directions`` of them, sampled every
``step_m``) ends before its first sample that

* lies in the image ``free_tolerance_m`` in front of every surface the camera measured
  within ``window_px`` of its pixel (the camera would have seen it: free space), or
* passes through our own arm at the given postures (capsules; the bout starts with
  both robots in their guards, clear of each other), or below the floor;

a stick so cut shorter than ``min_length_m`` is ruled out. What is left is where the
shinai may be, none of it more likely than the rest (`hidden_shinai`: a
geometry.HiddenSticks); the planner refuses a swing that meets more than a share of
them (planning/hidden_risk.py). A shinai the camera sees whole leaves a few sticks along
it; one out of the image, a wide fan below it (member 25: ~700 of ~1300).

API: ``hidden_shinai(cloud, root_C, toward_C, *, avoid=None, floor_C=None, config=None)
-> HiddenSticks`` (in C, pure), ``possible_sticks`` (the same as directions and lengths),
``kote_front_C(position_C, axis_C, length_m)``, ``own_capsules_C(postures, robot, X_AC)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import minimum_filter

from shunjun_drake.config import check, spec
from shunjun_drake.geometry import HiddenSticks
from shunjun_drake.perception.config import DetectorConfig
from shunjun_drake.perception.segmentation import robot_capsules_C, self_mask


@dataclass
class HiddenShinaiConfig:
    """Parameters of hidden_shinai (SI units)."""
    # The shinai's reach from the kote's front end to its tip at most (the family's
    # tsuba 3-5 cm out, shinai 18-26 cm: 0.315) [m].
    reach_m: float = field(default=0.33, metadata=spec(0.05, 2.0, "m"))
    # Samples along each stick from this far out of the kote, this far apart [m].
    start_m: float = field(default=0.02, metadata=spec(0.0, 0.5, "m"))
    step_m: float = field(default=0.01, metadata=spec(0.002, 0.1, "m"))
    # The shinai's radius (the family's 11 mm) plus a margin [m]: each stick's radius.
    radius_m: float = field(default=0.015, metadata=spec(0.0, 0.1, "m"))
    # The sticks point toward us within this angle [deg] (the family's guards: 32-61).
    cone_deg: float = field(default=70.0, metadata=spec(1.0, 180.0, "deg"))
    # Directions tried over the whole sphere (those in the cone are kept).
    directions: int = field(default=4000, metadata=spec(10, 10**6))
    # A sample this far in front of the measured surface at its pixel is free space [m]
    # (the shinai's radius and the depth noise).
    free_tolerance_m: float = field(default=0.03, metadata=spec(0.0, 0.5, "m"))
    # ... of every surface measured within this window about its pixel [px] (the root's
    # uncertainty: 21 px is 4 cm at 40 cm).
    window_px: int = field(default=21, metadata=spec(1, 201, "px"))
    # A stick the evidence cuts shorter than this (from the kote's front end) is ruled out
    # (the family's shortest: tsuba 3 cm out, shinai 18 cm) [m].
    min_length_m: float = field(default=0.15, metadata=spec(0.0, 2.0, "m"))
    # Every this many-th possible stick is kept (the planner judges a swing by the share
    # of them it meets: 4000 directions leave up to ~800 in the cone; 4 keeps ~200).
    keep_every: int = field(default=4, metadata=spec(1, 1000))
    # ... each from this far out of the kote (every stick starts at its front end: a
    # swing near it meets all of them, though the hilt and tsuba there are the seen
    # boxes' and the model's; the family's tsuba is 3-5 cm out) [m].
    judged_from_m: float = field(default=0.05, metadata=spec(0.0, 0.5, "m"))
    # Our own arm's links and shinai as `own_capsules_C` encloses them [m] (their
    # servos' half thickness and the shinai's radius: the self-removal capsules'
    # generous radii would rule out a low guard that passes close to our chudan).
    own_arm_radius_m: float = field(default=0.02, metadata=spec(0.0, 0.2, "m"))
    own_shinai_radius_m: float = field(default=0.011, metadata=spec(0.0, 0.2, "m"))

    def validate(self, source: str = "HiddenShinaiConfig") -> HiddenShinaiConfig:
        """Self, or ConfigError naming ``source`` and the first bad field."""
        return check(self, source, fix="Fix that value in the hidden-shinai config.")


def own_capsules_C(postures, robot, X_AC, config: HiddenShinaiConfig | None = None):
    """(segments (N, 2, 3), radii (N,)) in C of our arm at each of `postures` (servo
    angles [rad]): what `possible_sticks` avoids."""
    cfg = config or HiddenShinaiConfig()
    thin = DetectorConfig(arm_radius_m=cfg.own_arm_radius_m,
                          shinai_radius_m=cfg.own_shinai_radius_m, self_margin_m=0.0)
    parts = [robot_capsules_C(np.asarray(q, float), robot, X_AC, thin) for q in postures]
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))


def kote_front_C(position_C, axis_C, length_m: float) -> np.ndarray:
    """The end of a kote (centre, axis, length in C) nearer the camera: where its shinai
    leaves it (the opponent holds it toward us)."""
    c = np.asarray(position_C, float)
    a = np.asarray(axis_C, float)
    a = a / np.linalg.norm(a)
    if a @ c > 0:       # the camera is at C's origin: the end toward it
        a = -a
    return c + 0.5 * float(length_m) * a


def pinhole_of_cloud(cloud: np.ndarray) -> tuple[float, float, float, float] | None:
    """(fx, cx, fy, cy) [px] of an organized cloud (H, W, >=3) in C, fitted by least
    squares to its valid points (u = fx x / z + cx, v = fy y / z + cy); None with fewer
    than 50 valid points."""
    P = np.asarray(cloud[..., :3], float)
    v, u = np.nonzero(np.isfinite(P).all(axis=-1) & (P[..., 2] > 0))
    if len(u) < 50:
        return None
    x, y = P[v, u, 0] / P[v, u, 2], P[v, u, 1] / P[v, u, 2]
    fx, cx = np.linalg.lstsq(np.column_stack([x, np.ones_like(x)]), u, rcond=None)[0]
    fy, cy = np.linalg.lstsq(np.column_stack([y, np.ones_like(y)]), v, rcond=None)[0]
    return float(fx), float(cx), float(fy), float(cy)


def fan_directions(toward_C, cone_deg: float, n: int) -> np.ndarray:
    """(D, 3) unit vectors within cone_deg of toward_C (a Fibonacci lattice of n over the
    sphere)."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = math.pi * (1 + math.sqrt(5)) * k
    r = np.sqrt(1 - z * z)
    d = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    w = np.asarray(toward_C, float) / np.linalg.norm(toward_C)
    return d[d @ w >= math.cos(math.radians(cone_deg))]


def possible_sticks(cloud: np.ndarray, root_C, toward_C, *, avoid=None, floor_C=None,
                    config: HiddenShinaiConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(directions (K, 3), lengths (K,) [m]) of the sticks from root_C that the image,
    `avoid` (segments (N, 2, 3), radii (N,) in C, or None) and the floor (`floor_C`: a
    point on it and its upward normal, or None) leave possible: each as long as it can
    be, at most reach_m, at least min_length_m (see the module docstring)."""
    cfg = config or HiddenShinaiConfig()
    d = fan_directions(toward_C, cfg.cone_deg, cfg.directions)
    s = np.arange(cfg.start_m, cfg.reach_m + 1e-9, cfg.step_m)
    P = np.asarray(root_C, float) + d[:, None, :] * s[None, :, None]       # (D, S, 3)
    blocked = np.zeros(P.shape[:2], bool)
    pinhole = pinhole_of_cloud(cloud)
    if pinhole is not None and len(d):      # else the image tells nothing
        fx, cx, fy, cy = pinhole
        H, W = cloud.shape[:2]
        z = P[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.rint(fx * P[..., 0] / z + cx)
            v = np.rint(fy * P[..., 1] / z + cy)
        inside = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        # The nearest surface measured within window_px: a stick from a root a centimetre
        # off the true one runs beside the seen shinai, not over it. (No return is
        # nothing within range; a window over the image's border may hide something
        # beyond it: not free.)
        depth = np.asarray(cloud[..., 2], float)
        depth = minimum_filter(np.where(np.isfinite(depth), depth, np.inf),
                               size=cfg.window_px, mode="constant", cval=-np.inf)
        zm = np.full(z.shape, np.nan)
        zm[inside] = depth[v[inside].astype(int), u[inside].astype(int)]
        with np.errstate(invalid="ignore"):
            blocked = inside & (z < zm - cfg.free_tolerance_m)
    if floor_C is not None:
        point, up = (np.asarray(v, float) for v in floor_C)
        blocked |= ((P - point) @ (up / np.linalg.norm(up))) < cfg.radius_m
    if avoid is not None and len(avoid[0]):
        seg, radii = avoid
        blocked |= self_mask(P.reshape(-1, 3), np.asarray(seg, float),
                             np.asarray(radii, float) + cfg.radius_m).reshape(blocked.shape)
    # Each stick ends before its first blocked sample (the shinai may be shorter).
    first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), len(s))
    length = np.where(first > 0, s[np.maximum(first - 1, 0)], 0.0)
    length = np.where(first == len(s), cfg.reach_m, length)
    keep = length >= cfg.min_length_m
    return d[keep], length[keep]


def hidden_shinai(cloud: np.ndarray, root_C, toward_C, *, avoid=None, floor_C=None,
                  config: HiddenShinaiConfig | None = None) -> HiddenSticks:
    """The sticks (in C) from root_C the image, `avoid` and the floor leave possible
    (`possible_sticks`), every ``keep_every``-th of them, each as long as it can be, from
    ``judged_from_m`` out."""
    cfg = (config or HiddenShinaiConfig()).validate()
    d, length = possible_sticks(cloud, root_C, toward_C, avoid=avoid, floor_C=floor_C,
                                config=cfg)
    root = np.asarray(root_C, float)
    d, length = d[::cfg.keep_every], length[::cfg.keep_every]
    return HiddenSticks((root + cfg.judged_from_m * d).reshape(-1, 3),
                        (root + length[:, None] * d).reshape(-1, 3), cfg.radius_m, "C")
