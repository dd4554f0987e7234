"""A family of simulated opponents: seeded variations of the targets, body, arm, guard and colours.

Every ROBO-剣 team builds its own robot; only the target colours are fixed
(red men, yellow kote, blue do). ``opponent_member(seed)`` draws one robot
from the ranges below (member 0 is the shipped opponent, scene/opponent.py),
and ``OpponentSpec.sdf()`` is its model. The Scenario names a member with
``opponent: {member: 7}`` (OpponentPlacement.member); add_scene then loads it
instead of models/opponent.sdf. The naming contract of the shipped model holds
for every member: model ``opponent``, body ``opponent_body``, valid targets
named ``men``, ``kote`` and ``do`` (hits.py judges by these names), every
other geometry is an obstacle (a touch is a foul), decoys included.

Ranges (drawn uniformly unless said otherwise) [m]:

* men: a sphere, radius 0.030-0.070, on a neck above the body;
* kote: a cylinder (radius 0.015-0.040, i.e. 30-80 mm across) or a square
  box (half width 0.015-0.040), 0.030-0.080 long, its axis toward us (turned
  up to +-10 deg) and dipping 15-35 deg toward its tip (the forearm's slope in
  chudan), at the end of the forearm;
* do: an upright cylinder, an upright square box (radius = half width) or a
  curved plate (the front arc, 70-110 deg, of a cylinder standing out of the
  body), radius 0.030-0.080 (plate 0.050-0.080), 0.060-0.200 long; a plate's
  centre (``TargetSpec.xyz_O``) is its centre of curvature at mid height;
* body: a box or an upright cylinder, 0.10-0.20 wide; forearm a box or a
  cylinder; grey shades 0.3-0.75;
* guard: the shinai across the body (forward, to its right, down), raised
  (forward and up) or low (forward and down), its direction jittered +-8 deg;
* target colours: hue within +-6 deg of the rule colours, saturation 0.75-0.95,
  value 0.65-0.95; ``light_scale`` 0.7-1.3 (the arena's light, for SimCamera);
* decoys (0-2, named ``decoy_*``): target colours on shapes outside that
  kind's family -- a red box or cylinder (not a men), a blue ball (not a do),
  a yellow ball (not a kote) -- beside the body.
"""

import colorsys
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RollPitchYaw

from shunjun_drake.rules import TARGET_KINDS
from shunjun_drake.scene.models import static_model_sdf
from shunjun_drake.scene.opponent import (
    DO_LENGTH_M,
    DO_RADIUS_M,
    KOTE_LENGTH_M,
    KOTE_RADIUS_M,
    MEN_RADIUS_M,
    OPPONENT_MODEL_NAME,
    TARGET_FRICTION,
    TARGET_RGBA,
    opponent_parts,
)
from shunjun_drake.scene.parts import SHINAI_WHITE, Part

#: The shapes of each target kind in the family (and for the detector).
KIND_SHAPES = {"men": ("sphere",), "kote": ("cylinder", "box"),
               "do": ("cylinder", "box", "plate")}
#: Documented size ranges [m]: (radius lo, hi), (length lo, hi); a box's radius is its half width.
MEN_RADIUS_RANGE_M = (0.030, 0.070)
KOTE_RADIUS_RANGE_M = (0.015, 0.040)
KOTE_LENGTH_RANGE_M = (0.030, 0.080)
DO_RADIUS_RANGE_M = (0.030, 0.080)
PLATE_RADIUS_RANGE_M = (0.050, 0.080)
DO_LENGTH_RANGE_M = (0.060, 0.200)
KOTE_TILT_RANGE_DEG = (15.0, 35.0)
GUARDS = ("across", "raised", "low")
#: Shinai directions in O (x toward us, z up) of the guard postures, before jitter.
_GUARD_DIR = {"across": (0.844, -0.298, -0.447), "raised": (0.60, -0.15, 0.78),
              "low": (0.70, -0.15, -0.70)}
#: Height of the kote above the do's centre for each guard [m].
_GUARD_KOTE_DZ = {"across": 0.04, "raised": 0.09, "low": -0.03}


@dataclass(frozen=True)
class TargetSpec:
    """One valid target of a member: shape, size, pose in O and colour (truth for tests)."""
    kind: str               # men | kote | do
    shape: str              # sphere | cylinder | box | plate
    radius_m: float         # sphere, cylinder and plate radius; a box's half width
    length_m: float = 0.0   # along the axis (kote: toward us, do: vertical); sphere 0
    xyz_O: tuple = (0.0, 0.0, 0.0)   # centre in O (a plate's: its centre of curvature)
    axis_O: tuple = (0.0, 0.0, 1.0)  # unit axis in O (sphere: unused)
    rgba: tuple = (1.0, 1.0, 1.0, 1.0)
    arc_deg: float = 0.0    # plate: the arc standing out of the body


@dataclass(frozen=True)
class OpponentSpec:
    """One member of the family: its targets, guard, light and the model's parts."""
    member: int
    targets: tuple          # TargetSpec for men, kote, do (in that order)
    parts: tuple            # every Part of the model (targets, obstacles, decoys)
    guard: str = "across"   # across | raised | low
    light_scale: float = 1.0
    decoys: tuple = field(default_factory=tuple)  # names of the decoy parts

    def target(self, kind: str) -> TargetSpec:
        return next(t for t in self.targets if t.kind == kind)

    def target_centres_O(self) -> dict[str, np.ndarray]:
        """True centres of the valid targets in O [m] (ground truth for perception)."""
        return {t.kind: np.array(t.xyz_O, float) for t in self.targets}

    def obstacle_parts(self) -> list[Part]:
        """The parts that are not valid targets (body, arm, shinai, decoys...)."""
        return [p for p in self.parts if p.name not in TARGET_KINDS]

    def sdf(self) -> str:
        """The member's SDFormat model (the shipped file's naming contract)."""
        return static_model_sdf(OPPONENT_MODEL_NAME, "opponent_body", list(self.parts),
                                f"opponent family member {self.member}, frame O")


def _along(d) -> tuple:
    d = np.asarray(d, float) / np.linalg.norm(d)
    pitch = math.acos(max(-1.0, min(1.0, d[2])))
    return (0.0, pitch, math.atan2(d[1], d[0]))


def _shipped() -> OpponentSpec:
    parts = opponent_parts()
    by = {p.name: p for p in parts}
    targets = (
        TargetSpec("men", "sphere", MEN_RADIUS_M, 0.0, tuple(by["men"].xyz),
                   rgba=TARGET_RGBA["men"]),
        TargetSpec("kote", "cylinder", KOTE_RADIUS_M, KOTE_LENGTH_M, tuple(by["kote"].xyz),
                   (1.0, 0.0, 0.0), TARGET_RGBA["kote"]),
        TargetSpec("do", "cylinder", DO_RADIUS_M, DO_LENGTH_M, tuple(by["do"].xyz),
                   (0.0, 0.0, 1.0), TARGET_RGBA["do"]))
    return OpponentSpec(0, targets, tuple(parts))


def _shade(rgba, rng) -> tuple:
    h, _, _ = colorsys.rgb_to_hsv(*rgba[:3])
    h = (h + rng.uniform(-6, 6) / 360.0) % 1.0
    r, g, b = colorsys.hsv_to_rgb(h, rng.uniform(0.75, 0.95), rng.uniform(0.65, 0.95))
    return (round(r, 3), round(g, 3), round(b, 3), 1.0)


def _grey(rng) -> tuple:
    v = round(float(rng.uniform(0.3, 0.75)), 3)
    return (v, v, round(v * 1.02, 3), 1.0)


def opponent_member(seed: int) -> OpponentSpec:
    """Family member `seed` (an int >= 0): the same robot for the same seed; 0 is the shipped one."""
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"opponent member {seed} is negative; members are 0, 1, 2, ...")
    if seed == 0:
        return _shipped()
    rng = np.random.default_rng([0x5EED, seed])
    u = rng.uniform
    grey = _grey(rng)
    # do first: it decides the body (a plate stands out of a box body deep enough to hold it).
    do_shape = str(rng.choice(KIND_SHAPES["do"]))
    do_len = u(*DO_LENGTH_RANGE_M)
    # Raised on a post (0.21-0.25 m) so that the targets stand in our camera's view.
    body_bottom = u(0.21, 0.25)
    body_h = max(u(0.16, 0.26), do_len + 0.03)
    body_w = u(0.10, 0.20)
    body_d = u(0.08, 0.14)
    arc = 0.0
    if do_shape == "plate":
        do_r = u(*PLATE_RADIUS_RANGE_M)
        arc = u(70, 110)
        body_w = max(body_w, 2 * do_r + 0.01)
        depth_in = do_r * math.cos(math.radians(arc / 2))  # axis behind the front face
        body_d = max(body_d, depth_in + do_r + 0.01)
        body_shape = "box"
    else:
        do_r = u(*DO_RADIUS_RANGE_M)
        body_shape = "box" if rng.uniform() < 0.7 else "cylinder"
    if body_shape == "cylinder":
        body_d = body_w
    front = body_d / 2
    body_z = body_bottom + body_h / 2
    do_z = body_bottom + 0.015 + do_len / 2 + u(0, max(0.0, body_h - do_len - 0.03))
    do_yaw = 0.0
    if do_shape == "plate":
        do_x = front - depth_in
    elif do_shape == "box":
        do_x = front + do_r * u(0.6, 0.9)
        do_yaw = math.radians(u(-10, 10))
    else:
        do_x = front + do_r * u(0.6, 0.9)
    parts = [Part("base", "box", (0.20, 0.20, 0.012), (0, 0, 0.006), rgba=(0.35, 0.35, 0.37, 1),
                  mass_kg=1.0),
             Part("post", "cylinder", (0.03, body_bottom - 0.01), (0, 0, (body_bottom + 0.01) / 2),
                  rgba=grey, mass_kg=0.2)]
    if body_shape == "box":
        parts.append(Part("body", "box", (body_d, body_w, body_h), (0, 0, body_z), rgba=grey,
                          mass_kg=0.8))
    else:
        parts.append(Part("body", "cylinder", (body_w / 2, body_h), (0, 0, body_z), rgba=grey,
                          mass_kg=0.8))
    # men on a neck
    men_r = u(*MEN_RADIUS_RANGE_M)
    neck_h = u(0.03, 0.06)
    top = body_bottom + body_h
    men_xyz = (round(u(0.0, 0.04), 4), 0.0, top + neck_h + 0.8 * men_r)
    parts.append(Part("neck", "cylinder", (0.02, neck_h + 0.01), (0.01, 0, top + neck_h / 2),
                      rgba=grey, mass_kg=0.05))
    rgba = {k: _shade(TARGET_RGBA[k], rng) for k in TARGET_KINDS}
    parts.append(Part("men", "sphere", (men_r,), men_xyz, rgba=rgba["men"], mass_kg=0.1,
                      friction=TARGET_FRICTION))
    do_xyz = (do_x, 0.0, do_z)
    if do_shape == "box":
        parts.append(Part("do", "box", (2 * do_r, 2 * do_r, do_len), do_xyz, (0, 0, do_yaw),
                          rgba=rgba["do"], mass_kg=0.1, friction=TARGET_FRICTION))
    else:
        parts.append(Part("do", "cylinder", (do_r, do_len), do_xyz, rgba=rgba["do"],
                          mass_kg=0.1, friction=TARGET_FRICTION))
    # kote at the end of the forearm, beside the do on the opponent's right (-y)
    guard = str(rng.choice(GUARDS))
    kote_shape = str(rng.choice(KIND_SHAPES["kote"]))
    kote_r = u(*KOTE_RADIUS_RANGE_M)
    kote_len = u(*KOTE_LENGTH_RANGE_M)
    side = max(body_w / 2, do_r) + kote_r + u(0.015, 0.03)
    kote_yaw = math.radians(u(-10, 10))
    kote_z = min(max(do_z + _GUARD_KOTE_DZ[guard] + u(-0.02, 0.02), 0.27), top + 0.02)
    kote_xyz = (front + u(0.05, 0.09), -side, kote_z)
    # The forearm's slope in chudan: the kote's axis dips toward its tip (drawn
    # apart, so that the other draws stay as they were).
    tilt = math.radians(np.random.default_rng([0x5EED, seed, 1]).uniform(*KOTE_TILT_RANGE_DEG))
    axis = (math.cos(tilt) * math.cos(kote_yaw), math.cos(tilt) * math.sin(kote_yaw),
            -math.sin(tilt))
    if kote_shape == "box":
        parts.append(Part("kote", "box", (kote_len, 2 * kote_r, 2 * kote_r), kote_xyz,
                          (0, tilt, kote_yaw), rgba=rgba["kote"], mass_kg=0.05,
                          friction=TARGET_FRICTION))
    else:
        parts.append(Part("kote", "cylinder", (kote_r, kote_len), kote_xyz, _along(axis),
                          rgba=rgba["kote"], mass_kg=0.05, friction=TARGET_FRICTION))
    kote = np.array(kote_xyz)
    back = kote - kote_len / 2 * np.array(axis)
    arm_len = max(back[0] + 0.01, 0.04)
    arm_t = u(0.02, 0.035)
    arm_c = (arm_len / 2 - 0.005, -side, float(back[2]))
    if rng.uniform() < 0.5:
        parts.append(Part("forearm", "box", (arm_len, arm_t, arm_t), arm_c, rgba=grey,
                          mass_kg=0.1))
    else:
        parts.append(Part("forearm", "cylinder", (arm_t / 2, arm_len), arm_c,
                          (0, math.pi / 2, 0), rgba=grey, mass_kg=0.1))
    d = np.asarray(_GUARD_DIR[guard], float)
    d = d / np.linalg.norm(d)
    d = np.asarray(RollPitchYaw(*np.radians(rng.uniform(-8, 8, 3))).ToRotationMatrix().multiply(d))
    start = kote + (kote_len / 2 + 0.005) * np.array(axis)
    tsuba_r = u(0.02, 0.035)
    tsuba_c = start + u(0.03, 0.05) * d
    shinai_len = u(0.18, 0.26)
    shinai_c = tsuba_c + (0.005 + shinai_len / 2) * d
    parts += [Part("tsuba", "cylinder", (tsuba_r, 0.006), tuple(tsuba_c), _along(d),
                   rgba=(0.1, 0.1, 0.1, 1), mass_kg=0.02),
              Part("shinai", "cylinder", (0.011, shinai_len), tuple(shinai_c), _along(d),
                   rgba=SHINAI_WHITE, mass_kg=0.06)]
    decoys = _decoys(rng, rgba, men_r, side + kote_r, body_bottom, top)
    parts += decoys
    targets = (
        TargetSpec("men", "sphere", men_r, 0.0, men_xyz, rgba=rgba["men"]),
        TargetSpec("kote", kote_shape, kote_r, kote_len, tuple(kote_xyz), axis, rgba["kote"]),
        TargetSpec("do", do_shape, do_r, do_len, do_xyz, (0.0, 0.0, 1.0), rgba["do"], arc))
    return OpponentSpec(seed, targets, tuple(parts), guard, round(float(u(0.7, 1.3)), 3),
                        tuple(p.name for p in decoys))


def _decoys(rng, rgba, men_r, kote_side, bottom, top) -> list[Part]:
    """0-2 look-alikes on the opponent's right (the side our camera sees best): one on its
    shoulder beside the men, one at its hip beyond the kote; target colours on shapes
    outside the kind's family."""
    n = int(rng.choice([0, 1, 1, 2, 2]))
    menu = ["red_box", "red_cylinder", "blue_ball", "yellow_ball"]
    out = []
    for i, what in enumerate(rng.choice(menu, size=n, replace=False)):
        name = f"decoy_{what}"
        if what == "red_box":
            s = _u(rng, 0.04, 0.08)
            kind, size, rpy, rgba_ = "box", (s, s, s), (0, 0, math.radians(_u(rng, 0, 45))), "men"
        elif what == "red_cylinder":
            r, s = _u(rng, 0.02, 0.035), _u(rng, 0.06, 0.1)
            kind, size, rpy, rgba_ = "cylinder", (r, s), (0, 0, 0), "men"
        else:
            r = _u(rng, 0.03, 0.05) if what == "blue_ball" else _u(rng, 0.02, 0.035)
            kind, size, rpy = "sphere", (r,), (0, 0, 0)
            s, rgba_ = 2 * r, "do" if what == "blue_ball" else "kote"
        half = max(size[:2]) if kind != "box" else s * 0.71
        if i == 0:  # on the shoulder, clear of the men
            xyz = (-0.04, -(men_r + 0.03 + half), top + s / 2 + 0.005)
        else:  # at the hip, beyond the kote
            xyz = (0.05, -(kote_side + 0.05 + half), bottom + 0.04 + s / 2)
        out.append(Part(name, kind, size, xyz, rpy, rgba=rgba[rgba_], mass_kg=0.05))
    return out


def _u(rng, lo: float, hi: float) -> float:
    return round(float(rng.uniform(lo, hi)), 4)
