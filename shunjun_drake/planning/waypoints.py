"""The planner's named postures and the wind-up each technique uses, as data.

`waypoints.yaml` (shipped beside this module) holds chudan and the wind-up
postures (front, 45 and 90 degrees left and right) in servo angles, which
wind-up each technique passes through from each side, and the IK's starts.
"""


import copy
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shunjun_drake.config import check, load_yaml, spec, yaml_file
from shunjun_drake.errors import ConfigError
from shunjun_drake.planning.techniques import SIDES, check_technique, sides_of
from shunjun_drake.robot import JOINT_NAMES, PER_JOINT, RobotParams
from shunjun_drake.rules import TECHNIQUES

WAYPOINTS_FILE = Path(__file__).resolve().parent / "waypoints.yaml"

# (path, modification time) -> the parsed file: parsing the YAML costs ~20 ms, a
# copy of the result ~0.1 ms, and every plan without a waypoint set loads it.
_PARSED: dict = {}


#: A posture: five servo angles within +-pi [rad], each named by its joint when bad.
_POSTURE = spec(-math.pi, math.pi, "rad", **PER_JOINT)


@dataclass
class TechniqueWaypoints:
    """The sides a technique may strike from and the wind-up of each."""
    # Sides in order of preference (at least one); the first is the default.
    sides: list[str] = field(default_factory=list, metadata=spec(choices=SIDES, n=(1, 2, 3)))
    # side -> names of the wind-up postures to try, in order.
    windup: dict[str, list[str]] = field(default_factory=dict)
    # Wind-ups made from the strike posture itself, tried before the named ones:
    # the wrist pitch backed off by each of these angles [rad] toward the side the
    # blow comes from, so the last part of the swing is a wrist snap in the
    # strike's own plane (the seed's do: wound up to the side, struck sideways).
    backoff_rad: list[float] = field(default_factory=list, metadata=spec(0, math.pi, "rad"))
    # Tsuki: a wind-up made by drawing the strike posture back along the shinai by
    # this much [m], direction kept, so the thrust comes in along its own axis (0: none;
    # at most 0.3 m, half the arm's reach).
    retract_m: float = field(default=0.0, metadata=spec(0, 0.3, "m"))


@dataclass
class WaypointSet:
    """Named postures [servo rad] and the techniques' wind-ups."""
    # Name of the home (guard) posture.
    home: str = "chudan"
    # name -> servo angles [rad] (5).
    postures: dict[str, list[float]] = field(default_factory=dict, metadata=_POSTURE)
    # technique -> its sides and wind-ups.
    techniques: dict[str, TechniqueWaypoints] = field(default_factory=dict)
    # Names of the postures the IK starts from (after the previous solution).
    ik_starts: list[str] = field(default_factory=list)
    # "technique/side" -> a strike posture [servo rad] solved at the default
    # opponent placement: the IK's first start when there is no previous solution.
    ik_seeds: dict[str, list[float]] = field(default_factory=dict, metadata=_POSTURE)

    def cross_checks(self):
        """Every name resolves: techniques, sides, wind-ups, IK starts and seeds."""
        known = f"defined postures are {sorted(self.postures)}"
        if self.home not in self.postures:
            yield "home", f"no posture of that name; {known}"
        for tech, tw in self.techniques.items():
            if tech not in TECHNIQUES:
                yield f"techniques.{tech}", f"unknown technique; valid ones are {list(TECHNIQUES)}"
                continue
            for i, side in enumerate(tw.sides):
                if side not in sides_of(tech):
                    yield f"techniques.{tech}.sides[{i}]", f"{tech} has the sides {sides_of(tech)}"
                elif side not in tw.windup:
                    yield (f"techniques.{tech}.sides[{i}]", f"side {side!r} has no wind-up; add "
                           f"it under techniques.{tech}.windup")
            for side, names in tw.windup.items():
                for i, name in enumerate(names):
                    if name not in self.postures:
                        yield f"techniques.{tech}.windup.{side}[{i}]", f"not a posture; {known}"
        for i, name in enumerate(self.ik_starts):
            if name not in self.postures:
                yield f"ik_starts[{i}]", f"not a posture; {known}"
        for key in self.ik_seeds:
            tech, _, side = key.partition("/")
            if tech not in TECHNIQUES or side not in sides_of(tech):
                yield f"ik_seeds.{key}", "expected the key TECHNIQUE/SIDE of a technique's side"

    def seed(self, technique: str, side: str) -> np.ndarray | None:
        q = self.ik_seeds.get(f"{technique}/{side}")
        return None if q is None else np.asarray(q, float)

    def posture(self, name: str) -> np.ndarray:
        if name not in self.postures:
            raise ConfigError(f"waypoint {name!r} is not defined; defined postures are "
                              f"{sorted(self.postures)}")
        return np.asarray(self.postures[name], float)

    @property
    def home_posture(self) -> np.ndarray:
        return self.posture(self.home)

    def sides(self, technique: str) -> list[str]:
        check_technique(technique)
        if technique not in self.techniques:
            raise ConfigError(f"waypoints define no technique {technique!r}; they define "
                              f"{sorted(self.techniques)}")
        return list(self.techniques[technique].sides)

    def windups(self, technique: str, side: str) -> list[tuple[str, np.ndarray]]:
        """The wind-ups to try for technique from side, in order: (name, servo angles)."""
        sides = self.sides(technique)
        if side not in sides:
            raise ConfigError(f"technique {technique!r} cannot strike from side {side!r}; "
                              f"valid sides are {sides}")
        return [(n, self.posture(n)) for n in self.techniques[technique].windup[side]]

    def validate(self, robot: RobotParams, source: str = "waypoints") -> "WaypointSet":
        """Every field checked (config.check), every posture within robot's limits."""
        check(self, source, fix="Fix it in the waypoint file.")
        lo, hi = robot.lower, robot.upper
        for name, q in self.postures.items():
            for i, v in enumerate(q):
                if not lo[i] <= v <= hi[i]:
                    raise ConfigError(f"{source}: posture {name!r} joint {JOINT_NAMES[i]} = "
                                      f"{v} rad is outside [{lo[i]:.3f}, {hi[i]:.3f}] rad of "
                                      f"robot `{robot.name}`")
        return self


def load_waypoints(filename: str | os.PathLike | None = None, *,
                   robot: RobotParams | None = None) -> WaypointSet:
    """Load the waypoint set (the shipped one by default) and check it against robot."""
    path = Path(filename) if filename is not None else WAYPOINTS_FILE
    if not path.is_file():
        raise ConfigError(f"waypoint file {path} does not exist; the shipped one is "
                          f"{WAYPOINTS_FILE}")
    key = (str(path), path.stat().st_mtime_ns)
    if key not in _PARSED:
        _PARSED[key] = load_yaml(WaypointSet, yaml_file(path, "waypoint"),
                                 fix="Fix it in the waypoint file.")
    wp = copy.deepcopy(_PARSED[key])
    if robot is not None:
        wp.validate(robot, str(path))
    return wp
