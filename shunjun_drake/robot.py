"""RobotParams: the arm's link lengths, joint zero offsets and joint limits.

All values are SI (m, rad, s). The YAML form mirrors the dataclass, loaded
with ``pydrake.common.yaml`` so unknown keys and wrong types are rejected, and
then range-checked here so a bad value is named with its field.

Two named instances ship with the package:

* ``nominal`` -- what a ruler gives (117, 121, 337 mm, zero offsets): the
  controller's model before calibration.
* ``seed_measured`` -- the seed robot as its calibration found it (124.35,
  123.45, 311.703 mm and the seed's trims): the simulation's default *true*
  robot.
"""


import copy
import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from shunjun_drake.errors import ConfigError, JointLimitError, ModelFileError

NUM_JOINTS = 5

JOINT_NAMES = (
    "shoulder_pitch",
    "upper_arm_twist",
    "elbow_pitch",
    "forearm_twist",
    "wrist_pitch",
)

#: The axis each joint turns about, in its own (moving) link frame.
JOINT_AXES = ("x", "z", "x", "z", "x")

#: Servo model per joint (servos.md section 1).
SERVO_MODELS = ("KRS-6003RHV", "KRS-4034HV", "KRS-4033HV", "KRS-3304", "KRS-3304")

_DEG = math.pi / 180.0


def _default_lower() -> list[float]:
    # Shoulder: 270 deg of servo travel placed so that it reaches straight
    # behind (+180 deg). Elbow: folds to 158 deg, the rest of 270 deg on the
    # other side. Others: +-135 deg about neutral (servos.md section 5).
    return [-90 * _DEG, -135 * _DEG, -112 * _DEG, -135 * _DEG, -135 * _DEG]


def _default_upper() -> list[float]:
    return [180 * _DEG, 135 * _DEG, 158 * _DEG, 135 * _DEG, 135 * _DEG]


@dataclass
class RobotParams:
    """Geometry and limits of the 5-DOF arm (SI units throughout)."""

    # A label carried into files made from this robot (calibrations, samples).
    name: str = "nominal"
    # Shoulder-pitch axis to elbow-pitch axis, L0 + L1 [m].
    upper_arm_m: float = 0.117
    # Elbow-pitch axis to wrist-pitch axis, L2 + L3 [m].
    lower_arm_m: float = 0.121
    # Wrist-pitch axis to the shinai tip, L4 [m].
    wrist_to_tip_m: float = 0.337
    # Where the upper-arm twist sits, as the fraction L0 / (L0 + L1). Does not
    # change the kinematics (only sums matter), only the mass placement.
    upper_twist_fraction: float = 0.32
    # Where the forearm twist sits, L2 / (L2 + L3).
    lower_twist_fraction: float = 0.40
    # Length of the shinai's valid striking part, measured from the tip [m].
    valid_part_m: float = 0.10
    # Shinai shaft radius [m].
    shinai_radius_m: float = 0.011
    # True joint angle = servo angle + offset [rad]; the seed's "trim".
    joint_offsets_rad: list[float] = field(default_factory=lambda: [0.0] * 5)
    # Joint position limits in the servo's own angle [rad].
    position_lower_rad: list[float] = field(default_factory=_default_lower)
    position_upper_rad: list[float] = field(default_factory=_default_upper)
    # Planner velocity limits, 0.8 x the no-load speed [rad/s] (servos.md 2).
    velocity_limit_rad_s: list[float] = field(
        default_factory=lambda: [3.81, 4.93, 4.93, 5.24, 5.24])
    # Planner acceleration limits [rad/s^2] (servos.md 3, an estimate).
    acceleration_limit_rad_s2: list[float] = field(
        default_factory=lambda: [40.0, 80.0, 40.0, 100.0, 100.0])
    # Effort limits, 0.8 x stall torque [N m] (servos.md 5).
    effort_limit_nm: list[float] = field(
        default_factory=lambda: [5.26, 3.27, 1.96, 1.09, 1.09])

    # --- derived views -----------------------------------------------------
    @property
    def link_lengths_m(self) -> np.ndarray:
        """[L0, L1, L2, L3, L4] with the twist splits applied [m]."""
        l0 = self.upper_arm_m * self.upper_twist_fraction
        l2 = self.lower_arm_m * self.lower_twist_fraction
        return np.array([l0, self.upper_arm_m - l0, l2,
                         self.lower_arm_m - l2, self.wrist_to_tip_m])

    @property
    def lengths3_m(self) -> np.ndarray:
        """The three calibrated sums [upper arm, lower arm, wrist-to-tip] [m]."""
        return np.array([self.upper_arm_m, self.lower_arm_m, self.wrist_to_tip_m])

    @property
    def offsets(self) -> np.ndarray:
        return np.asarray(self.joint_offsets_rad, dtype=float)

    @property
    def lower(self) -> np.ndarray:
        return np.asarray(self.position_lower_rad, dtype=float)

    @property
    def upper(self) -> np.ndarray:
        return np.asarray(self.position_upper_rad, dtype=float)

    @property
    def velocity_limit(self) -> np.ndarray:
        return np.asarray(self.velocity_limit_rad_s, dtype=float)

    @property
    def acceleration_limit(self) -> np.ndarray:
        return np.asarray(self.acceleration_limit_rad_s2, dtype=float)

    @property
    def effort_limit(self) -> np.ndarray:
        return np.asarray(self.effort_limit_nm, dtype=float)

    @property
    def reach_m(self) -> float:
        return float(self.upper_arm_m + self.lower_arm_m + self.wrist_to_tip_m)

    def replace(self, **changes) -> "RobotParams":
        """A copy with some fields changed (the original is left alone)."""
        out = dataclasses.replace(copy.deepcopy(self), **changes)
        out.validate()
        return out

    # --- checks ------------------------------------------------------------
    def validate(self, source: str = "RobotParams") -> "RobotParams":
        """Raise ConfigError naming the first bad field; return self."""
        def bad(field_name, value, want):
            raise ConfigError(
                f"{source}: field `{field_name}` = {value!r} is invalid: {want}. "
                f"Fix the value in the robot YAML.")

        for name, lo, hi in (("upper_arm_m", 0.03, 0.5), ("lower_arm_m", 0.03, 0.5),
                             ("wrist_to_tip_m", 0.05, 1.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                bad(name, v, f"expected a length in metres within [{lo}, {hi}]")
        for name in ("upper_twist_fraction", "lower_twist_fraction"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.05 <= v <= 0.95):
                bad(name, v, "expected a fraction within [0.05, 0.95]")
        if not (0.01 <= self.valid_part_m <= self.wrist_to_tip_m):
            bad("valid_part_m", self.valid_part_m,
                f"expected within [0.01, wrist_to_tip_m={self.wrist_to_tip_m}] m")
        if not (0.002 <= self.shinai_radius_m <= 0.05):
            bad("shinai_radius_m", self.shinai_radius_m, "expected within [0.002, 0.05] m")
        vectors = {
            "joint_offsets_rad": (-0.5, 0.5),
            "position_lower_rad": (-math.pi - 1e-9, math.pi + 1e-9),
            "position_upper_rad": (-math.pi - 1e-9, math.pi + 1e-9),
            "velocity_limit_rad_s": (1e-3, 20.0),
            "acceleration_limit_rad_s2": (1e-2, 2000.0),
            "effort_limit_nm": (1e-3, 50.0),
        }
        for name, (lo, hi) in vectors.items():
            v = getattr(self, name)
            if not isinstance(v, (list, tuple, np.ndarray)) or len(v) != NUM_JOINTS:
                bad(name, v, f"expected a list of {NUM_JOINTS} numbers, one per joint "
                    f"{list(JOINT_NAMES)}")
            for i, x in enumerate(v):
                if not (isinstance(x, (int, float, np.floating)) and math.isfinite(x)
                        and lo <= x <= hi):
                    bad(f"{name}[{i}] ({JOINT_NAMES[i]})", x,
                        f"expected a finite number within [{lo:g}, {hi:g}]")
        for i in range(NUM_JOINTS):
            if self.position_lower_rad[i] >= self.position_upper_rad[i]:
                bad(f"position_lower_rad[{i}] ({JOINT_NAMES[i]})", self.position_lower_rad[i],
                    f"must be below position_upper_rad[{i}] = {self.position_upper_rad[i]}")
        return self

    def check_command(self, q: np.ndarray, source: str = "command") -> None:
        """Raise JointLimitError if q (servo angles, rad) is NaN or out of limits."""
        q = np.asarray(q, dtype=float)
        if q.shape != (NUM_JOINTS,):
            raise JointLimitError(f"{source}: expected {NUM_JOINTS} joint angles, got shape {q.shape}")
        for i in range(NUM_JOINTS):
            if not math.isfinite(q[i]):
                raise JointLimitError(
                    f"{source}: joint `{JOINT_NAMES[i]}` command is {q[i]}; a finite angle in rad "
                    f"is required")
            if not (self.lower[i] - 1e-9 <= q[i] <= self.upper[i] + 1e-9):
                raise JointLimitError(
                    f"{source}: joint `{JOINT_NAMES[i]}` command {q[i]:.4f} rad is outside the "
                    f"limits [{self.lower[i]:.4f}, {self.upper[i]:.4f}] rad "
                    f"(robot `{self.name}` position_lower_rad/position_upper_rad); refused")


def nominal() -> RobotParams:
    """The ruler model: the controller's robot before calibration."""
    return RobotParams(name="nominal")


def seed_measured() -> RobotParams:
    """The seed's calibrated robot: the simulation's default true robot."""
    return RobotParams(
        name="seed_measured",
        upper_arm_m=0.12435,
        lower_arm_m=0.12345,
        wrist_to_tip_m=0.311703,
        joint_offsets_rad=[0.0, 0.03636, -0.02826, 0.02369, -0.05309],
    )


NAMED_ROBOTS = {"nominal": nominal, "seed_measured": seed_measured}


def named_robot(name: str) -> RobotParams:
    """One of the shipped robots by name."""
    try:
        return NAMED_ROBOTS[name]()
    except KeyError:
        raise ConfigError(
            f"unknown robot name {name!r}; valid names are {sorted(NAMED_ROBOTS)} "
            f"or a path to a robot YAML file") from None


def load_robot_params(filename: str | os.PathLike | None = None, *,
                      data: str | None = None) -> RobotParams:
    """Load RobotParams from a YAML file (or a YAML string) and range-check it."""
    source = str(filename) if filename is not None else "<yaml string>"
    if filename is not None and not Path(filename).is_file():
        raise ModelFileError(f"robot file {filename} does not exist; pass a path to a robot "
                             f"YAML file or one of {sorted(NAMED_ROBOTS)}")
    try:
        if filename is not None:
            params = yaml_load_typed(schema=RobotParams, filename=str(filename))
        else:
            params = yaml_load_typed(schema=RobotParams, data=data)
    except (RuntimeError, ValueError, TypeError) as e:
        raise yaml_error(RobotParams, source, e, filename=filename, data=data) from e
    return params.validate(source)


def yaml_error(schema, source: str, error: Exception, *, filename=None, data=None) -> ConfigError:
    """A ConfigError for a YAML load failure that names the offending top-level field.

    pydrake's loader reports a bad scalar ("could not convert string to float")
    without saying where; re-loading each top-level key alone finds it.
    """
    import yaml  # pyyaml ships with drake's dependencies
    try:
        text = Path(filename).read_text() if filename is not None else data
        doc = yaml.load(text, Loader=_TagTolerantLoader) or {}
    except Exception:  # noqa: BLE001 - fall back to the loader's own message
        doc = {}
    if isinstance(doc, dict):
        lines = (text or "").splitlines()
        for key in doc:
            snippet = [ln for ln in _top_level_block(lines, key)]
            try:
                yaml_load_typed(schema=schema, data="\n".join(snippet))
            except Exception as e2:  # noqa: BLE001
                return ConfigError(f"{source}: field `{key}`: {e2}. Fix that value in the YAML.")
    return ConfigError(f"{source}: {error}")


class _TagTolerantLoader(__import__("yaml").SafeLoader):
    """SafeLoader that accepts pydrake's `!Tag` union markers."""


def _any_tag(loader, suffix, node):
    if isinstance(node, __import__("yaml").MappingNode):
        return loader.construct_mapping(node)
    if isinstance(node, __import__("yaml").SequenceNode):
        return loader.construct_sequence(node)
    return loader.construct_scalar(node)


_TagTolerantLoader.add_multi_constructor("!", _any_tag)


def _top_level_block(lines: list[str], key: str) -> list[str]:
    """The lines of `key`'s top-level entry in a block-style YAML document."""
    out, inside = [], False
    for ln in lines:
        top = ln and not ln[0].isspace() and not ln.startswith("#")
        if top:
            inside = ln.split(":", 1)[0].strip() == key
        if inside:
            out.append(ln)
    return out


def save_robot_params(params: RobotParams, filename: str | os.PathLike) -> None:
    """Write params as YAML atomically (temp file then rename)."""
    params.validate()
    path = Path(filename)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(yaml_dump_typed(params))
    os.replace(tmp, path)


def resolve_robot(spec: str) -> RobotParams:
    """A robot from a shipped name or a YAML path."""
    if spec in NAMED_ROBOTS:
        return named_robot(spec)
    if spec.endswith((".yaml", ".yml")) or os.sep in spec:
        return load_robot_params(spec)
    return named_robot(spec)


#: The chudan (home) guard posture in servo angles [rad]: upper arm down,
#: elbow folded, shinai raised about 40 degrees with its tip short of the opponent.
CHUDAN_RAD = [-1.3, 0.0, 2.3, 0.0, -0.3]
