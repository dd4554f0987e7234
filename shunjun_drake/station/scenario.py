"""Scenario dataclasses and load_scenario: what the station is made of, from YAML.

A scenario (a shipped name such as `sim_camera`, or a YAML path; read by
config.load_yaml, which wraps yaml_load_typed) decides the servo backend (`!SimServos {}` or
`!IcsServos {...}`), the camera backend and where the opponent stands. Unknown
keys, wrong types and out-of-range values (each field's `spec`) are refused
with the field, the file, line and column named.
The files a scenario names (robot and calibration YAML, a replay folder, a RealSense
recording) are
resolved against the working directory.
"""

import math
import os
from dataclasses import dataclass, field

from shunjun_drake.calibration.io import apply_calibration, load_calibration
from shunjun_drake.camera.config import (
    MirrorCamera,
    NoCamera,
    RealSenseCamera,
    ReplayCamera,
    SimCamera,
)
from shunjun_drake.config import YamlText, check, load_yaml, spec, yaml_file
from shunjun_drake.errors import ShunjunError
from shunjun_drake.hits import MAX_CONTACT_FORCE_N
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.match.calls import CallConfig
from shunjun_drake.resources import scenario_path
from shunjun_drake.robot import CHUDAN_RAD, PER_JOINT, RobotParams, resolve_robot
from shunjun_drake.scene.motion import OpponentMotion
from shunjun_drake.scene.opponent import OpponentPlacement
from shunjun_drake.scene.placement import CameraPose


@dataclass
class SimServos:
    """Simulate the servos with the MultibodyPlant (PD actuators, speed-limited setpoints).

    The bounds are a hundred times the defaults or more: a stiffer or heavier
    servo than that is a typo, not a servo.
    """
    # Plant and servo update period [s].
    time_step_s: float = field(default=0.004, metadata=spec(1e-4, 0.01, "s"))
    # PD gains per joint [N m / rad] and [N m s / rad].
    position_gain: list[float] = field(
        default_factory=lambda: [300.0, 150.0, 120.0, 40.0, 40.0],
        metadata=spec(0, 1e5, "N m/rad", **PER_JOINT))
    damping_gain: list[float] = field(default_factory=lambda: [9.0, 3.0, 3.5, 1.2, 1.2],
                                      metadata=spec(0, 1e4, "N m s/rad", **PER_JOINT))
    # The servos' own acceleration [rad/s^2]: between the planner's limits and servos.md's
    # upper-bound estimates (section 3), so that the effort limits can deliver it.
    servo_acceleration_rad_s2: list[float] = field(
        default_factory=lambda: [60.0, 100.0, 60.0, 120.0, 120.0],
        metadata=spec(0, 1e4, "rad/s^2", lo_open=True, **PER_JOINT))
    # The servos' response delay [s]: from a command to the servo acting on it (the bus
    # transaction and the servo's control period), rounded to whole time steps.
    servo_delay_s: list[float] = field(default_factory=lambda: [0.0] * 5,
                                       metadata=spec(0, 0.2, "s", **PER_JOINT))
    # Inertia each servo assumes for its acceleration feed-forward [kg m^2]: the rotor
    # inertia (RobotParams.rotor_inertia_kgm2) plus half the worst-case arm inertia of
    # servos.md section 3.
    feedforward_inertia_kgm2: list[float] = field(
        default_factory=lambda: [0.0185, 0.0076, 0.0076, 0.003, 0.003],
        metadata=spec(0, 1, "kg m^2", **PER_JOINT))
    # Quantise measured positions to ICS counts (0.034 deg), as the real servos report.
    quantize_measured: bool = True


@dataclass
class Scenario:
    """Everything that decides what the station is made of."""
    # Seed of every random generator in the station (32 bits, as Drake's RandomGenerator's).
    random_seed: int = field(default=0, metadata=spec(0, 2**32 - 1))
    # The simulated (true) robot: a shipped name or a robot YAML path.
    true_robot: str = field(default="seed_measured", metadata=spec(nonempty=True))
    # The controller's model of the robot before calibration: a name or YAML path.
    robot: str = field(default="nominal", metadata=spec(nonempty=True))
    # A calibration YAML applied to `robot` ("" for none).
    calibration: str = ""
    # Servo backend: !SimServos {} or !IcsServos {port: ..., baudrate: ...}.
    servos: SimServos | IcsServos = field(default_factory=SimServos)
    # Camera backend: !NoCamera {}, !SimCamera {...}, !ReplayCamera {folder: ...},
    # !RealSenseCamera {serial: ..., playback: ...} or, on !IcsServos, !MirrorCamera {...}
    # (hardware in the loop: diagrams/hil.yaml).
    camera: NoCamera | SimCamera | ReplayCamera | RealSenseCamera | MirrorCamera = field(
        default_factory=NoCamera)
    # Where the camera is mounted (the simulated camera's true pose).
    camera_pose: CameraPose = field(default_factory=CameraPose)
    # Where the opponent stands.
    opponent: OpponentPlacement = field(default_factory=OpponentPlacement)
    # How it moves (scene/motion.py: still, sway, advance, guard, stops, mixed; in simulation).
    opponent_motion: OpponentMotion = field(default_factory=OpponentMotion)
    # Put a green calibration marker sphere on the shinai tip.
    calibration_marker: bool = False
    # Servo angles at t = 0 [rad] (the station checks them against the true robot's limits).
    initial_position_rad: list[float] = field(default_factory=lambda: list(CHUDAN_RAD),
                                              metadata=spec(-math.pi, math.pi, "rad",
                                                            **PER_JOINT))
    # Period of the hit monitor's distance queries [s].
    hit_check_period_s: float = field(default=0.004, metadata=spec(1e-4, 0.1, "s"))
    # The hardest contact the arm may make (what the servos and the shinai take); a
    # harder one is a breakage, a foul (hits.MAX_CONTACT_FORCE_N) [N].
    max_contact_force_n: float = field(default=MAX_CONTACT_FORCE_N,
                                       metadata=spec(0.0, 1e4, "N", lo_open=True))
    # The technique's call before every strike: speech or clips, the ALSA device, and what
    # a strike does without an audio device (match/calls.py).
    calls: CallConfig = field(default_factory=CallConfig)

    def cross_checks(self):
        """The robots and the calibration the scenario names load, and a MirrorCamera has a
        mirror to render (config.check applies it)."""
        if isinstance(self.camera, MirrorCamera) and not isinstance(self.servos, IcsServos):
            yield "camera", ("!MirrorCamera renders the real station's mirror (servos: "
                             "!IcsServos); in simulation use !SimCamera")
        for name in ("true_robot", "robot"):
            try:
                resolve_robot(getattr(self, name))
            except ShunjunError as e:
                yield name, e
        if self.calibration:
            try:
                controller_robot(self)
            except ShunjunError as e:
                yield "calibration", e


_FIX = "Fix that value in the scenario YAML."


def load_scenario(filename: str | os.PathLike | None = None, *, data: str | None = None,
                  overrides: str | None = None) -> Scenario:
    """Load a Scenario from a YAML file or a shipped scenario's name (then `data`, then
    `overrides`, YAML strings, on top), checked by config.load_yaml."""
    docs = []
    if filename is not None:
        docs.append(yaml_file(scenario_path(filename), "scenario"))
    if data is not None:
        docs.append(YamlText(data, "<yaml>"))
    if overrides:
        docs.append(YamlText(overrides, "<overrides>"))
    return load_yaml(Scenario, *docs, source=f"scenario {filename or '<yaml>'}", fix=_FIX)


def validate_scenario(s: Scenario, source: str = "scenario") -> Scenario:
    """Check a scenario built in code as load_scenario checks a file (config.check)."""
    return check(s, source, fix=_FIX)


def controller_robot(scenario: Scenario) -> RobotParams:
    """The controller's model: `robot`, with `calibration` applied when given."""
    robot = resolve_robot(scenario.robot)
    if scenario.calibration:
        robot = apply_calibration(robot, load_calibration(scenario.calibration))
    return robot


