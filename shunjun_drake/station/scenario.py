"""Scenario dataclasses and load_scenario: what the station is made of, from YAML.

A scenario (a shipped name such as `sim_camera`, or a YAML path; loaded with
yaml_load_typed) decides the servo backend (`!SimServos {}` or
`!IcsServos {...}`), the camera backend and where the opponent stands. Unknown
keys, wrong types and out-of-range values are refused with the field named.
The files a scenario names (robot and calibration YAML, a replay folder) are
resolved against the working directory.
"""

import math
import os
from dataclasses import dataclass, field

from pydrake.common.yaml import yaml_load_typed

from shunjun_drake.calibration.io import apply_calibration, load_calibration
from shunjun_drake.camera.config import NoCamera, ReplayCamera, SimCamera
from shunjun_drake.errors import ConfigError
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.resources import scenario_path
from shunjun_drake.robot import CHUDAN_RAD, JOINT_NAMES, NUM_JOINTS, RobotParams, resolve_robot, yaml_error
from shunjun_drake.scene.opponent import OpponentPlacement
from shunjun_drake.scene.placement import CameraPose


@dataclass
class SimServos:
    """Simulate the servos with the MultibodyPlant (PD actuators, speed-limited setpoints)."""
    # Plant and servo update period [s].
    time_step_s: float = 0.004
    # PD gains per joint [N m / rad] and [N m s / rad].
    position_gain: list[float] = field(default_factory=lambda: [300.0, 150.0, 120.0, 40.0, 40.0])
    damping_gain: list[float] = field(default_factory=lambda: [9.0, 3.0, 3.5, 1.2, 1.2])
    # Motor inertia reflected through each servo's gearbox [kg m^2] (an estimate:
    # ~1e-7 kg m^2 rotors behind ~300:1 gears); it also keeps the dynamics well conditioned.
    rotor_inertia_kgm2: list[float] = field(default_factory=lambda: [0.008, 0.004, 0.004, 0.002, 0.002])
    # The servos' own acceleration [rad/s^2]: between the planner's limits and servos.md's
    # upper-bound estimates (section 3), so that the effort limits can deliver it.
    servo_acceleration_rad_s2: list[float] = field(
        default_factory=lambda: [60.0, 100.0, 60.0, 120.0, 120.0])
    # Inertia each servo assumes for its acceleration feed-forward [kg m^2]: the
    # rotor inertia plus half the worst-case arm inertia of servos.md section 3.
    feedforward_inertia_kgm2: list[float] = field(
        default_factory=lambda: [0.0185, 0.0076, 0.0076, 0.003, 0.003])
    # Quantise measured positions to ICS counts (0.034 deg), as the real servos report.
    quantize_measured: bool = True



@dataclass
class Scenario:
    """Everything that decides what the station is made of."""
    # Seed of every random generator in the station.
    random_seed: int = 0
    # The simulated (true) robot: a shipped name or a robot YAML path.
    true_robot: str = "seed_measured"
    # The controller's model of the robot before calibration: a name or YAML path.
    robot: str = "nominal"
    # A calibration YAML applied to `robot` ("" for none).
    calibration: str = ""
    # Servo backend: !SimServos {} or !IcsServos {port: ..., baudrate: ...}.
    servos: SimServos | IcsServos = field(default_factory=SimServos)
    # Camera backend: !NoCamera {}, !SimCamera {...} or !ReplayCamera {folder: ...}.
    camera: NoCamera | SimCamera | ReplayCamera = field(default_factory=NoCamera)
    # Where the camera is mounted (the simulated camera's true pose).
    camera_pose: CameraPose = field(default_factory=CameraPose)
    # Where the opponent stands.
    opponent: OpponentPlacement = field(default_factory=OpponentPlacement)
    # Put a green calibration marker sphere on the shinai tip.
    calibration_marker: bool = False
    # Servo angles at t = 0 [rad].
    initial_position_rad: list[float] = field(default_factory=lambda: list(CHUDAN_RAD))
    # Period of the hit monitor's distance queries [s].
    hit_check_period_s: float = 0.004


def load_scenario(filename: str | os.PathLike | None = None, *, data: str | None = None,
                  overrides: str | None = None) -> Scenario:
    """Load a Scenario from a YAML file or a shipped scenario's name (then `data`, then
    `overrides`, YAML strings, on top)."""
    scenario = Scenario()
    try:
        if filename is not None:
            path = scenario_path(filename)
            scenario = yaml_load_typed(schema=Scenario, filename=str(path), defaults=scenario)
        if data is not None:
            scenario = yaml_load_typed(schema=Scenario, data=data, defaults=scenario)
        if overrides:
            scenario = yaml_load_typed(schema=Scenario, data=overrides, defaults=scenario)
    except (RuntimeError, ValueError, TypeError) as e:
        raise yaml_error(Scenario, f"scenario {filename or '<yaml>'}", e,
                         filename=filename if data is None and not overrides else None,
                         data=data if data is not None else overrides) from e
    validate_scenario(scenario, str(filename or "<yaml>"))
    return scenario


def validate_scenario(s: Scenario, source: str = "scenario") -> None:
    """Range checks that the YAML types alone do not catch."""
    if len(s.initial_position_rad) != NUM_JOINTS:
        raise ConfigError(f"{source}: `initial_position_rad` needs {NUM_JOINTS} angles "
                          f"{list(JOINT_NAMES)}, got {s.initial_position_rad}")
    if not 0.1 <= s.opponent.distance_m <= 2.0:
        raise ConfigError(f"{source}: `opponent.distance_m` = {s.opponent.distance_m} m is out of "
                          f"range [0.1, 2.0] m (the rules put the robots 0.5 m apart)")
    if isinstance(s.servos, SimServos):
        if not 1e-4 <= s.servos.time_step_s <= 0.01:
            raise ConfigError(f"{source}: `servos.time_step_s` = {s.servos.time_step_s} s is out "
                              f"of range [1e-4, 0.01] s")
        for name in ("position_gain", "damping_gain", "rotor_inertia_kgm2",
                     "servo_acceleration_rad_s2", "feedforward_inertia_kgm2"):
            v = getattr(s.servos, name)
            if len(v) != NUM_JOINTS or not all(math.isfinite(x) and x >= 0 for x in v):
                raise ConfigError(f"{source}: `servos.{name}` must be {NUM_JOINTS} "
                                  f"non-negative numbers, got {v}")
    if isinstance(s.servos, IcsServos):
        s.servos.validate(f"{source}: servos")
    if len(s.camera_pose.xyz_m) != 3 or len(s.camera_pose.rpy_deg) != 3 or len(
            s.camera_pose.scale) != 3:
        raise ConfigError(f"{source}: `camera_pose` needs 3 values each in xyz_m, rpy_deg, scale")
    if not 1e-4 <= s.hit_check_period_s <= 0.1:
        raise ConfigError(f"{source}: `hit_check_period_s` = {s.hit_check_period_s} is out of "
                          f"range [1e-4, 0.1] s")
    resolve_robot(s.true_robot)
    resolve_robot(s.robot)


def controller_robot(scenario: Scenario) -> RobotParams:
    """The controller's model: `robot`, with `calibration` applied when given."""
    robot = resolve_robot(scenario.robot)
    if scenario.calibration:
        robot = apply_calibration(robot, load_calibration(scenario.calibration))
    return robot


