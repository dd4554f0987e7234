"""Scenarios and the station: one Diagram for simulation, replay or the real robot.

A scenario file in diagrams/ (YAML, loaded with yaml_load_typed) decides the
servo backend (`!SimServos {}` or `!IcsServos {...}`), the camera backend
and where the opponent stands; `make_station(scenario)` builds the Diagram.
Whatever the backend, the station exports the ServoInterface contract:

* input ``position`` -- servo angles [rad] (5);
* outputs ``position_commanded``, ``position_measured`` (5),
  ``state_estimated`` (10) and ``status`` (ServoStatus);
* plus ``query_object``, ``body_poses`` and ``plant_state`` of the plant (in
  the real station the plant mirrors the measured positions), ``contacts``
  (HitMonitor events, simulation only) and the camera's ports when a camera is
  configured.
"""


import argparse
import copy
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load_typed
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from . import scene
from .camera_config import NoCamera, ReplayCamera, SimCamera
from .errors import ConfigError, ModelFileError
from .ics.config import IcsServos
from .robot import JOINT_NAMES, NUM_JOINTS, RobotParams, resolve_robot, yaml_error

log = logging.getLogger(__name__)

REPO_DIR = Path(__file__).resolve().parent.parent
DIAGRAMS_DIR = REPO_DIR / "diagrams"

#: The chudan (home) guard posture in servo angles [rad]: upper arm down,
#: elbow folded, shinai raised about 40 degrees with its tip short of the opponent.
CHUDAN_RAD = [-1.3, 0.0, 2.3, 0.0, -0.3]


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
class CameraPose:
    """The camera's optical frame C in the arm frame A (x right, y down, z forward)."""
    # Position of C's origin in A [m].
    xyz_m: list[float] = field(
        default_factory=lambda: [float(v) for v in scene.seed_X_AC().translation()])
    # Orientation of C in A as roll, pitch, yaw [deg].
    rpy_deg: list[float] = field(default_factory=lambda: [
        float(v) for v in np.degrees(RollPitchYaw(scene.seed_X_AC().rotation()).vector())])
    # The camera's per-axis scale error on (x, y, z) of measured points (DESIGN.md's S).
    scale: list[float] = field(default_factory=lambda: [float(v) for v in scene.SEED_SCALE])

    def X_AC(self) -> RigidTransform:
        return RigidTransform(RollPitchYaw(np.radians(self.rpy_deg)), self.xyz_m)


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
    opponent: scene.OpponentPlacement = field(default_factory=scene.OpponentPlacement)
    # Put a green calibration marker sphere on the shinai tip.
    calibration_marker: bool = False
    # Servo angles at t = 0 [rad].
    initial_position_rad: list[float] = field(default_factory=lambda: list(CHUDAN_RAD))
    # Period of the hit monitor's distance queries [s].
    hit_check_period_s: float = 0.004


def load_scenario(filename: str | os.PathLike | None = None, *, data: str | None = None,
                  overrides: str | None = None) -> Scenario:
    """Load a Scenario from a YAML file (then `overrides`, a YAML string, on top)."""
    scenario = Scenario()
    try:
        if filename is not None:
            path = Path(filename)
            if not path.is_file():
                shipped = sorted(p.name for p in DIAGRAMS_DIR.glob("*.yaml"))
                raise ModelFileError(f"scenario file {filename} does not exist; shipped scenarios "
                                     f"in {DIAGRAMS_DIR}: {shipped}")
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
        from .calibration import apply_calibration, load_calibration
        robot = apply_calibration(robot, load_calibration(scenario.calibration))
    return robot


# --------------------------------------------------------------------------
@dataclass
class SceneModels:
    """Model instances and frames of a scene in a plant."""
    arm: object
    stand: object
    camera: object
    opponent: object | None
    X_WA: RigidTransform
    X_WC: RigidTransform


def add_scene(plant: MultibodyPlant, *, robot: RobotParams, camera_pose: CameraPose | None = None,
              opponent: scene.OpponentPlacement | None = None,
              marker: bool = False) -> SceneModels:
    """Add the arm (from `robot`), stand, camera and opponent to `plant` (not finalized).

    `opponent=None` leaves the opponent out (e.g. a planning plant that models
    obstacles itself).
    """
    camera_pose = camera_pose or CameraPose()
    parser = Parser(plant)
    parser.package_map().Add("shunjun_drake", str(scene.MODELS_DIR))
    (arm,) = parser.AddModelsFromString(scene.arm_sdf(robot, marker=marker), "sdf")
    (stand,) = parser.AddModels(str(scene.model_file("stand.sdf")))
    (camera,) = parser.AddModels(str(scene.model_file("camera.sdf")))
    X_WA = scene.X_WA
    X_WC = X_WA @ camera_pose.X_AC()
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("arm_base", arm), X_WA)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("stand_body", stand))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("camera_body", camera), X_WC)
    opp = None
    if opponent is not None:
        (opp,) = parser.AddModels(str(scene.opponent_file()))
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("opponent_body", opp),
                         opponent.X_WO())
    return SceneModels(arm, stand, camera, opp, X_WA, X_WC)


def arm_joint_indices(plant: MultibodyPlant, arm) -> list:
    return [plant.GetJointByName(n, arm).index() for n in JOINT_NAMES]


def _add_sim_servos(builder, plant, models, scenario, true_robot, ctrl_robot):
    from .servos import SimServoInterface
    cfg: SimServos = scenario.servos
    servo = builder.AddSystem(SimServoInterface(
        true_robot, ctrl_robot, period_s=cfg.time_step_s,
        initial_position_rad=scenario.initial_position_rad,
        quantize=cfg.quantize_measured, acceleration_rad_s2=cfg.servo_acceleration_rad_s2,
        inertia_kgm2=cfg.feedforward_inertia_kgm2))
    servo.set_name("servo_interface")
    builder.Connect(plant.get_state_output_port(models.arm), servo.GetInputPort("plant_state"))
    builder.Connect(servo.GetOutputPort("desired_state"),
                    plant.get_desired_state_input_port(models.arm))
    builder.Connect(servo.GetOutputPort("feedforward_torque"),
                    plant.get_actuation_input_port(models.arm))
    return servo


def make_station(scenario: Scenario, meshcat: Meshcat | None = None) -> Diagram:
    """Build the station Diagram described by `scenario` (which is not modified)."""
    scenario = copy.deepcopy(scenario)
    validate_scenario(scenario)
    ctrl_robot = controller_robot(scenario)
    hardware = isinstance(scenario.servos, IcsServos)
    # In simulation the plant is the true robot; on hardware it mirrors the
    # controller's model, driven by the measured positions.
    plant_robot = ctrl_robot if hardware else resolve_robot(scenario.true_robot)
    builder = DiagramBuilder()
    if hardware:
        # A plant that is never simulated: it holds the geometry, and the
        # measured positions place it in the SceneGraph.
        scene_graph = builder.AddSystem(SceneGraph())
        plant = MultibodyPlant(0.0)
        plant.RegisterAsSourceForSceneGraph(scene_graph)
    else:
        plant, scene_graph = AddMultibodyPlant(
            MultibodyPlantConfig(time_step=scenario.servos.time_step_s,
                                 discrete_contact_approximation="sap"), builder)
    plant.set_name("plant")
    scene_graph.set_name("scene_graph")
    models = add_scene(plant, robot=plant_robot, camera_pose=scenario.camera_pose,
                       opponent=scenario.opponent, marker=scenario.calibration_marker)
    if not hardware:
        cfg: SimServos = scenario.servos
        for i, name in enumerate(JOINT_NAMES):
            actuator = plant.GetJointActuatorByName(name, models.arm)
            actuator.set_controller_gains(PdControllerGains(p=cfg.position_gain[i],
                                                            d=cfg.damping_gain[i]))
            actuator.set_default_rotor_inertia(cfg.rotor_inertia_kgm2[i])
            actuator.set_default_gear_ratio(1.0)
    plant.Finalize()
    _set_default_positions(plant, models,
                           np.asarray(scenario.initial_position_rad) + plant_robot.offsets)

    if hardware:
        from .ics.interface import add_ics_servo_interface
        servo = add_ics_servo_interface(builder, scenario.servos, ctrl_robot)
        servo.set_name("servo_interface")
        plant_state = builder.AddSystem(ServoToTrueState(ctrl_robot))
        plant_state.set_name("servo_to_true_state")
        builder.Connect(servo.GetOutputPort("state_estimated"), plant_state.get_input_port(0))
        to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant,
                                                                    input_multibody_state=True))
        builder.Connect(plant_state.get_output_port(0), to_pose.get_input_port())
        builder.Connect(to_pose.get_output_port(),
                        scene_graph.get_source_pose_port(plant.get_source_id()))
        plant_state_port = plant_state.get_output_port(0)
    else:
        servo = _add_sim_servos(builder, plant, models, scenario, plant_robot, ctrl_robot)
        plant_state_port = plant.get_state_output_port(models.arm)
        builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")

    builder.ExportInput(servo.GetInputPort("position"), "position")
    for name in ("position_commanded", "position_measured", "state_estimated", "status"):
        builder.ExportOutput(servo.GetOutputPort(name), name)
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant_state_port, "plant_state")

    if not hardware:
        from .hits import HitMonitor
        monitor = builder.AddSystem(HitMonitor(scene_graph, plant,
                                               period_s=scenario.hit_check_period_s))
        monitor.set_name("hit_monitor")
        builder.Connect(plant.get_contact_results_output_port(),
                        monitor.GetInputPort("contact_results"))
        builder.Connect(plant.get_body_poses_output_port(), monitor.GetInputPort("body_poses"))
        builder.ExportOutput(monitor.get_output_port(0), "contacts")

    if not isinstance(scenario.camera, NoCamera):
        from .camera import add_camera_source
        add_camera_source(builder, scenario=scenario, plant=plant, scene_graph=scene_graph,
                          models=models)

    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                       MeshcatVisualizerParams(role=Role.kIllustration))

    diagram = builder.Build()
    diagram.set_name("shunjun_station")
    if hardware:
        diagram._plant_keepalive = plant  # the plant lives outside the diagram
    return diagram


def _set_default_positions(plant, models, q_true) -> None:
    for i, name in enumerate(JOINT_NAMES):
        plant.GetJointByName(name, models.arm).set_default_angle(float(q_true[i]))


class ServoToTrueState(LeafSystem):
    """[servo q, v] (10) -> the plant's true [q + offsets, v] (10), for the hardware mirror."""

    def __init__(self, robot: RobotParams):
        super().__init__()
        self._offsets = robot.offsets
        self.DeclareVectorInputPort("state_estimated", 2 * NUM_JOINTS)
        self.DeclareVectorOutputPort("plant_state", 2 * NUM_JOINTS, self._calc)

    def _calc(self, context, output):
        x = np.array(self.get_input_port(0).Eval(context))
        x[:NUM_JOINTS] += self._offsets
        output.SetFromVector(x)


def station_plant(diagram: Diagram) -> MultibodyPlant:
    return diagram.GetSubsystemByName("plant")


# --------------------------------------------------------------------------
def render_diagram_svg(scenario: Scenario, path: str | os.PathLike, max_depth: int = 1) -> Path:
    """Write the station's system diagram as SVG (needs Graphviz `dot` or pydot)."""
    import subprocess
    diagram = make_station(scenario)
    dot = diagram.GetGraphvizString(max_depth=max_depth)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        svg = subprocess.run(["dot", "-Tsvg"], input=dot.encode(), capture_output=True,
                             check=True).stdout
    except FileNotFoundError:
        raise ModelFileError("Graphviz `dot` is not installed; install it (Debian: "
                             "`apt-get install graphviz`) to render the diagram") from None
    tmp.write_bytes(svg)
    os.replace(tmp, path)
    path.with_suffix(".dot").write_text(dot)
    return path


def add_subparser(subparsers, name: str, help: str) -> None:
    p = subparsers.add_parser(name, help=help, description=(
        "Render the station's system diagram. Regenerates diagrams/<scenario>.svg "
        "(and the .dot source) from the scenario file."))
    p.add_argument("--scenario", default=str(DIAGRAMS_DIR / "sim.yaml"))
    p.add_argument("-o", "--output", default=None, help="SVG path (default: beside the scenario)")
    p.add_argument("--max-depth", type=int, default=1)
    p.set_defaults(func=_cli)


def _cli(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    out = args.output or str(Path(args.scenario).with_suffix(".svg"))
    print(render_diagram_svg(scenario, out, args.max_depth))
    return 0
