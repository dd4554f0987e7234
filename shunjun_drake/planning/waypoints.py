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
from pydrake.common.yaml import yaml_load_typed

from shunjun_drake.errors import ConfigError
from shunjun_drake.planning.techniques import check_technique, sides_of
from shunjun_drake.robot import JOINT_NAMES, NUM_JOINTS, RobotParams

WAYPOINTS_FILE = Path(__file__).resolve().parent / "waypoints.yaml"

# (path, modification time) -> the parsed file: parsing the YAML costs ~20 ms, a
# copy of the result ~0.1 ms, and every plan without a waypoint set loads it.
_PARSED: dict = {}


@dataclass
class TechniqueWaypoints:
    """The sides a technique may strike from and the wind-up of each."""
    # Sides in order of preference; the first is the default.
    sides: list[str] = field(default_factory=list)
    # side -> names of the wind-up postures to try, in order.
    windup: dict[str, list[str]] = field(default_factory=dict)
    # Wind-ups made from the strike posture itself, tried before the named ones:
    # the wrist pitch backed off by each of these angles [rad] toward the side the
    # blow comes from, so the last part of the swing is a wrist snap in the
    # strike's own plane (the seed's do: wound up to the side, struck sideways).
    backoff_rad: list[float] = field(default_factory=list)
    # Tsuki: a wind-up made by drawing the strike posture back along the shinai by
    # this much [m], direction kept, so the thrust comes in along its own axis (0: none).
    retract_m: float = 0.0


@dataclass
class WaypointSet:
    """Named postures [servo rad] and the techniques' wind-ups."""
    # Name of the home (guard) posture.
    home: str = "chudan"
    # name -> servo angles [rad] (5).
    postures: dict[str, list[float]] = field(default_factory=dict)
    # technique -> its sides and wind-ups.
    techniques: dict[str, TechniqueWaypoints] = field(default_factory=dict)
    # Names of the postures the IK starts from (after the previous solution).
    ik_starts: list[str] = field(default_factory=list)
    # "technique/side" -> a strike posture [servo rad] solved at the default
    # opponent placement: the IK's first start when there is no previous solution.
    ik_seeds: dict[str, list[float]] = field(default_factory=dict)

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
        """Every posture is 5 finite angles within robot's limits; every name resolves."""
        for name, q in self.postures.items():
            if len(q) != NUM_JOINTS or not all(math.isfinite(v) for v in q):
                raise ConfigError(f"{source}: posture {name!r} = {q} must be {NUM_JOINTS} "
                                  f"finite angles {list(JOINT_NAMES)} [rad]")
            lo, hi = robot.lower, robot.upper
            for i, v in enumerate(q):
                if not lo[i] <= v <= hi[i]:
                    raise ConfigError(f"{source}: posture {name!r} joint {JOINT_NAMES[i]} = "
                                      f"{v} rad is outside [{lo[i]:.3f}, {hi[i]:.3f}] rad of "
                                      f"robot `{robot.name}`")
        self.posture(self.home)
        for tech, tw in self.techniques.items():
            check_technique(tech)
            for side in tw.sides:
                if side not in sides_of(tech):
                    raise ConfigError(f"{source}: technique {tech!r} side {side!r} is not one "
                                      f"of {sides_of(tech)}")
                if side not in tw.windup:
                    raise ConfigError(f"{source}: technique {tech!r} side {side!r} has no "
                                      f"wind-up; add it under techniques.{tech}.windup")
                for name in tw.windup[side]:
                    self.posture(name)
        for name in self.ik_starts:
            self.posture(name)
        for key, q in self.ik_seeds.items():
            tech, _, side = key.partition("/")
            check_technique(tech)
            if side not in sides_of(tech):
                raise ConfigError(f"{source}: ik_seeds key {key!r}: side {side!r} is not one of "
                                  f"{sides_of(tech)}")
            if len(q) != NUM_JOINTS or not all(math.isfinite(v) for v in q):
                raise ConfigError(f"{source}: ik_seeds {key!r} = {q} must be {NUM_JOINTS} "
                                  f"finite angles [rad]")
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
        try:
            _PARSED[key] = yaml_load_typed(schema=WaypointSet, filename=str(path))
        except (RuntimeError, ValueError, TypeError) as e:
            raise ConfigError(f"waypoint file {path}: {e}") from e
    wp = copy.deepcopy(_PARSED[key])
    if robot is not None:
        wp.validate(robot, str(path))
    return wp
