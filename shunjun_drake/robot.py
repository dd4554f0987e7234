"""RobotParams: the arm's link lengths, joint zero offsets and joint limits.

All values are SI (m, rad, s). The YAML form mirrors the dataclass, read by
``config.load_yaml`` (pydrake's ``yaml_load_typed`` behind it), so unknown keys
and wrong types are rejected and every value is checked against the bounds
its field declares, a bad one named with its field and file:line:column.

Two named instances ship with the package:

* ``nominal`` -- what a ruler gives (117, 121, 337 mm, zero offsets): the
  controller's model before calibration.
* ``seed_measured`` -- the seed robot as its calibration found it (124.35,
  123.45, 311.703 mm and the seed's trims): the simulation's default *true*
  robot.

`shunjun servo identify` measures the servos' speed, acceleration and delay and
writes them here (the planner's limits), with where they came from
(:class:`ServoIdentification`).
"""


import copy
import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed

from shunjun_drake.atomic import write_text
from shunjun_drake.config import YamlText, check, load_yaml, spec, yaml_file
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
_PI = math.pi + 1e-9   # servo angles within +-pi (a rounding's margin)


def _default_lower() -> list[float]:
    # Shoulder: 270 deg of servo travel placed so that it reaches straight
    # behind (+180 deg). Elbow: folds to 158 deg, the rest of 270 deg on the
    # other side. Others: +-135 deg about neutral (servos.md section 5).
    return [-90 * _DEG, -135 * _DEG, -112 * _DEG, -135 * _DEG, -135 * _DEG]


def _default_upper() -> list[float]:
    return [180 * _DEG, 135 * _DEG, 158 * _DEG, 135 * _DEG, 135 * _DEG]


#: The spec keywords of a per-joint list: five values, a bad one named with its joint.
PER_JOINT = dict(n=NUM_JOINTS, labels=JOINT_NAMES, note="one per joint")


@dataclass
class JointServoFit:
    """What the identification found for one joint's servo, and how well the model fits."""
    joint: str = field(default="shoulder_pitch", metadata=spec(choices=JOINT_NAMES))
    # The servo's ICS ID (-1: a simulated servo).
    servo_id: int = field(default=-1, metadata=spec(-1, 31, note="-1: a simulated servo"))
    speed_rad_s: float = field(default=0.0, metadata=spec(0.0, 100.0, "rad/s"))
    acceleration_rad_s2: float = field(default=0.0, metadata=spec(0.0, 1e5, "rad/s^2"))
    delay_s: float = field(default=0.0, metadata=spec(0.0, 0.2, "s"))
    # Root-mean-square and largest difference of the fitted model from the readings [rad].
    rms_residual_rad: float = field(default=0.0, metadata=spec(0.0, 10.0, "rad"))
    max_residual_rad: float = field(default=0.0, metadata=spec(0.0, 10.0, "rad"))
    # Readings the fit used.
    samples: int = field(default=0, metadata=spec(0, 10**8))


@dataclass
class ServoIdentification:
    """Where a robot's speed, acceleration and delay came from (`shunjun servo identify`)."""
    # When, as ISO 8601 UTC.
    date: str = field(default="", metadata=spec(nonempty=True))
    # "ics" (servos on a bus, real or emulated) or "sim" (the simulated servos).
    backend: str = field(default="ics", metadata=spec(choices=("ics", "sim")))
    # The serial port ("" in simulation) and the scenario the servos were driven from.
    port: str = ""
    scenario: str = ""
    # How: the moves and the model fitted.
    method: str = ""
    # Amplitude of the moves about the home posture [rad].
    amplitude_rad: float = field(default=0.0, metadata=spec(0.0, _PI, "rad"))
    # One per identified joint.
    joints: list[JointServoFit] = field(default_factory=list)


@dataclass
class RobotParams:
    """Geometry and limits of the 5-DOF arm (SI units throughout).

    The ranges (``spec``) bound a plausible arm of this design: links from 3 to
    50 cm (the wrist-to-tip, the shinai, up to 1 m), servo angles within +-pi.
    """

    # A label carried into files made from this robot (calibrations, samples).
    name: str = field(default="nominal", metadata=spec(nonempty=True))
    # Shoulder-pitch axis to elbow-pitch axis, L0 + L1 [m].
    upper_arm_m: float = field(default=0.117, metadata=spec(0.03, 0.5, "m"))
    # Elbow-pitch axis to wrist-pitch axis, L2 + L3 [m].
    lower_arm_m: float = field(default=0.121, metadata=spec(0.03, 0.5, "m"))
    # Wrist-pitch axis to the shinai tip, L4 [m].
    wrist_to_tip_m: float = field(default=0.337, metadata=spec(0.05, 1.0, "m"))
    # Where the upper-arm twist sits, as the fraction L0 / (L0 + L1). Does not
    # change the kinematics (only sums matter), only the mass placement.
    upper_twist_fraction: float = field(default=0.32, metadata=spec(0.05, 0.95))
    # Where the forearm twist sits, L2 / (L2 + L3).
    lower_twist_fraction: float = field(default=0.40, metadata=spec(0.05, 0.95))
    # Length of the shinai's valid striking part, measured from the tip [m]
    # (at most wrist_to_tip_m, a cross check).
    valid_part_m: float = field(default=0.10, metadata=spec(0.01, 1.0, "m"))
    # Shinai shaft radius [m].
    shinai_radius_m: float = field(default=0.011, metadata=spec(0.002, 0.05, "m"))
    # True joint angle = servo angle + offset [rad]; the seed's "trim" (a trim beyond
    # half a radian is a mis-mounted horn, not a trim).
    joint_offsets_rad: list[float] = field(default_factory=lambda: [0.0] * 5,
                                           metadata=spec(-0.5, 0.5, "rad", **PER_JOINT))
    # Joint position limits in the servo's own angle [rad].
    position_lower_rad: list[float] = field(
        default_factory=_default_lower, metadata=spec(-_PI, _PI, "rad", **PER_JOINT))
    position_upper_rad: list[float] = field(
        default_factory=_default_upper, metadata=spec(-_PI, _PI, "rad", **PER_JOINT))
    # Planner velocity limits, 0.8 x the no-load speed [rad/s] (servos.md 2).
    velocity_limit_rad_s: list[float] = field(
        default_factory=lambda: [3.81, 4.93, 4.93, 5.24, 5.24],
        metadata=spec(1e-3, 20.0, "rad/s", **PER_JOINT))
    # Planner acceleration limits [rad/s^2]: what the simulated servos achieve, measured
    # from their step responses (station/steps.py, benchmarks/servo_steps.py: 0.8 rad steps
    # each way from two postures clear of contact, the smallest slope of the speed
    # between 20 and 80 % of its peak: 55.9, 100.6, 61.0, 117.9, 119.5 rad/s^2), rounded
    # down. servos.md 3 estimated 40, 80, 40, 100, 100 (a third of its upper bounds).
    acceleration_limit_rad_s2: list[float] = field(
        default_factory=lambda: [55.0, 100.0, 60.0, 115.0, 115.0],
        metadata=spec(1e-2, 2000.0, "rad/s^2", **PER_JOINT))
    # Effort limits, 0.8 x stall torque [N m] (servos.md 5).
    effort_limit_nm: list[float] = field(
        default_factory=lambda: [5.26, 3.27, 1.96, 1.09, 1.09],
        metadata=spec(1e-3, 50.0, "N m", **PER_JOINT))
    # Motor inertia reflected through each servo's gearbox, about its joint [kg m^2] (an
    # estimate: ~1e-7 kg m^2 rotors behind ~300:1 gears). The arm's model carries it
    # (scene/arm.py): the simulation's dynamics, and the planner's effective mass at a
    # strike's contact (planning/impact.py).
    rotor_inertia_kgm2: list[float] = field(
        default_factory=lambda: [0.008, 0.004, 0.004, 0.002, 0.002],
        metadata=spec(0.0, 1.0, "kg m^2", **PER_JOINT))
    # The servos' response delay, command to motion [s] (bus transaction and servo
    # control period; `shunjun servo identify` measures it).
    servo_delay_s: list[float] = field(default_factory=lambda: [0.0] * 5,
                                       metadata=spec(0.0, 0.2, "s", **PER_JOINT))
    # Where the speed, acceleration and delay came from, when they were identified.
    servo_identification: ServoIdentification | None = None

    def cross_checks(self):
        """Rules between fields, as (field, problem) pairs (config.check applies them)."""
        if self.valid_part_m > self.wrist_to_tip_m:
            yield "valid_part_m", f"expected at most wrist_to_tip_m = {self.wrist_to_tip_m} m"
        for i in range(NUM_JOINTS):
            if self.position_lower_rad[i] >= self.position_upper_rad[i]:
                yield (f"position_lower_rad[{i}]", f"must be below position_upper_rad[{i}] = "
                       f"{self.position_upper_rad[i]} ({JOINT_NAMES[i]})")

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
        return check(self, source, fix="Fix the value in the robot YAML.")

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
    if filename is not None and not Path(filename).is_file():
        raise ModelFileError(f"robot file {filename} does not exist; pass a path to a robot "
                             f"YAML file or one of {sorted(NAMED_ROBOTS)}")
    doc = yaml_file(filename, "robot") if filename is not None else YamlText(data or "")
    return load_yaml(RobotParams, doc, fix="Fix the value in the robot YAML.")


def save_robot_params(params: RobotParams, filename: str | os.PathLike) -> None:
    """Write params as YAML atomically (temp file then rename)."""
    params.validate()
    write_text(filename, yaml_dump_typed(params))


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
