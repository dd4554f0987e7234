"""An opponent profile: what a survey measured of another team's robot (targets and obstacles).

``shunjun perceive survey`` (perception/survey.py ``survey_opponent``) fuses a
few camera frames into an :class:`OpponentProfile`: each valid target's
measured shape and size (and where it stood, in the camera frame C), and the
opponent's non-target geometry as coarse boxes in C. Detection takes the sizes
as its prior (perception/survey.py ``profile_detector_config``), planning aims
at the measured surface (planning/model.py ``PlanningModel(profile=...)``).
A YAML file, loaded through config/ (every number bounded), written whole.
"""

import os
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_dump_typed

from shunjun_drake.atomic import write_text
from shunjun_drake.config import YamlText, check, load_yaml, spec, yaml_file

_FIX = "A profile is written by `shunjun perceive survey`; survey the opponent again."


@dataclass
class TargetProfile:
    """One valid target as measured: shape and size, and where it was seen (C) [m].

    Bounds: a target within 20 cm across and long, seen within 5 m.
    """
    # The fitted shape: sphere | cylinder | box (a curved plate fits as a cylinder).
    shape: str = field(default="sphere", metadata=spec(choices=("sphere", "cylinder", "box")))
    # Radius (a box's half width) and length along the axis (a sphere: 0) [m].
    radius_m: float = field(default=0.045, metadata=spec(0, 0.2, "m", lo_open=True))
    length_m: float = field(default=0.0, metadata=spec(0, 0.4, "m"))
    # Spread (standard deviation over the frames) of the radius and length [m].
    radius_std_m: float = field(default=0.0, metadata=spec(0, 0.2, "m"))
    length_std_m: float = field(default=0.0, metadata=spec(0, 0.4, "m"))
    # The median centre in C [m] and the unit axis in C (a sphere: [0, 0, 0]).
    position_C: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.5],
                                    metadata=spec(-5, 5, "m", n=3))
    axis_C: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0],
                                metadata=spec(-1, 1, n=3))
    # Frames in which it was found, of the survey's frames.
    frames: int = field(default=1, metadata=spec(1, 10**6))


@dataclass
class ObstacleBox:
    """A non-target part of the opponent as an oriented box in C (its centre, half sizes
    along its axes and its rotation as roll-pitch-yaw) [m], [deg]."""
    centre_C: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.5],
                                  metadata=spec(-5, 5, "m", n=3))
    half_extents_m: list[float] = field(default_factory=lambda: [0.01, 0.01, 0.01],
                                        metadata=spec(0, 2, "m", n=3))
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0],
                                 metadata=spec(-360, 360, "deg", n=3))
    # Points it was made of (in the frame that saw the most).
    points: int = field(default=1, metadata=spec(1, 10**7))


@dataclass
class OpponentProfile:
    """What a survey measured: targets by kind (men, kote, do) and the obstacles."""
    # Frames the survey fused.
    frames: int = field(default=1, metadata=spec(1, 10**6))
    targets: dict[str, TargetProfile] = field(default_factory=dict)
    obstacles: list[ObstacleBox] = field(default_factory=list)

    def cross_checks(self):
        for kind in self.targets:
            if kind not in ("men", "kote", "do"):
                yield f"targets.{kind}", "expected a target kind: men, kote or do"


def save_profile(profile: OpponentProfile, path: str | os.PathLike) -> Path:
    """Write the profile as YAML (whole: a temporary file renamed over the target)."""
    check(profile, "opponent profile", fix=_FIX)
    return write_text(path, "# shunjun_drake opponent profile (SI units; C: the camera frame)\n"
                      + yaml_dump_typed(profile))


def load_profile(path: str | os.PathLike | None = None, *, data: str | None = None
                 ) -> OpponentProfile:
    """An OpponentProfile from a YAML file (or a string), checked by config.load_yaml."""
    doc = yaml_file(path, "opponent profile") if path is not None else YamlText(data or "")
    return load_yaml(OpponentProfile, doc, fix=_FIX)
