"""The station: one Diagram for simulation, replay or the real robot.

`make_station(scenario)` builds a `Station`, a Drake Diagram that also hands
back its plant, scene graph, model instances and scenario (as the
manipulation course's station does). Whatever the backend, it exports the
ServoInterface contract:

* inputs ``position`` -- servo angles [rad] (5) -- and ``free`` (1, optional:
  the servos limp while above 0.5, the referee's 待て on request);
* outputs ``position_commanded``, ``position_measured`` (5),
  ``state_estimated`` (10) and ``status`` (ServoStatus);
* plus ``query_object``, ``body_poses`` and ``plant_state`` of the plant (in
  the real station the plant mirrors the measured positions), ``contacts``
  (HitMonitor events, simulation only), ``opponent_state`` (the joints' [q, v],
  8) of an opponent that moves (scenario ``opponent_motion``: in simulation, or
  on the real station in the loop with a MirrorCamera, whose mirror's opponent
  follows the same seeded profile) and the camera's ports when a camera is
  configured (a device camera adds ``camera_status``: whoever drives the arm
  from the camera holds while it is not ok).

The scenario's calibration must be one of the station's camera
(calibration/io.py's check_camera): it is refused, before anything moves, on a
station whose camera has another serial.
"""

import copy
import logging

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from shunjun_drake.calibration.io import check_camera, load_calibration
from shunjun_drake.camera.config import SIM_SERIAL, MirrorCamera, NoCamera
from shunjun_drake.errors import ConfigError
from shunjun_drake.hits import HitMonitor
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.ics.interface import add_ics_servo_interface
from shunjun_drake.robot import JOINT_NAMES, NUM_JOINTS, RobotParams, resolve_robot
from shunjun_drake.scene.placement import SceneModels, add_scene
from shunjun_drake.servos import SimServoInterface
from shunjun_drake.station.camera import add_camera_source
from shunjun_drake.station.opponent_motion import (
    MirrorState,
    add_opponent_motion,
    opponent_motion_source,
)
from shunjun_drake.station.scenario import Scenario, SimServos, controller_robot, validate_scenario

log = logging.getLogger(__name__)


class Station(Diagram):
    """The station Diagram with the parts that tools need from it.

    Ports: see the module docstring. In simulation the plant and scene graph
    are subsystems of the diagram; on hardware the plant is a geometry-only
    mirror outside it (never simulated: the measured positions place its
    geometry in the scene graph), kept alive here. :meth:`plant_context`
    hides the difference.
    """

    def __init__(self, builder: DiagramBuilder, *, plant: MultibodyPlant, scene_graph: SceneGraph,
                 models: SceneModels, scenario: Scenario, controller_robot: RobotParams,
                 plant_robot: RobotParams, hardware: bool):
        super().__init__()
        builder.BuildInto(self)
        self._plant = plant
        self._scene_graph = scene_graph
        #: Model instances and frames of the scene (arm, stand, camera, opponent).
        self.models = models
        #: The (validated, copied) scenario the station was built from.
        self.scenario = scenario
        #: The controller's model of the robot (the scenario's calibration applied).
        self.controller_robot = controller_robot
        #: The robot the plant is built from: the true robot in simulation, the
        #: controller's model on hardware (the mirror); with a MirrorCamera (hardware in
        #: the loop) the scenario's true robot, the emulated arm's geometry.
        self.plant_robot = plant_robot
        #: True for the real servos (IcsServos), False for the simulation.
        self.hardware = hardware

    def plant(self) -> MultibodyPlant:
        """The MultibodyPlant: the simulated robot, or on hardware the geometry mirror."""
        return self._plant

    def scene_graph(self) -> SceneGraph:
        return self._scene_graph

    def has_camera(self) -> bool:
        return self.HasOutputPort("point_cloud_C")

    def plant_context(self, root_context: Context) -> Context:
        """The plant's context at the station's state in `root_context` (a root context
        holding the station, or the station's own).

        Simulation: the plant's own subcontext (changing it changes the
        simulation). Hardware: a new context of the mirror plant with the arm
        at the station's ``plant_state`` (a copy; changing it changes nothing).
        """
        if not self.hardware:
            return self._plant.GetMyContextFromRoot(root_context)
        x = self.GetOutputPort("plant_state").Eval(self.GetMyContextFromRoot(root_context))
        context = self._plant.CreateDefaultContext()
        self._plant.SetPositionsAndVelocities(context, self.models.arm, x)
        if self.HasOutputPort("opponent_state"):    # the loop's moving opponent
            self._plant.SetPositionsAndVelocities(
                context, self.models.opponent, self.GetOutputPort("opponent_state").Eval(
                    self.GetMyContextFromRoot(root_context)))
        return context

    def camera_serial(self) -> str:
        """The identity of the camera the station measures with: the camera's serial
        (SIM_SERIAL for the simulated one, "" for a replay folder); without a camera,
        SIM_SERIAL in simulation (the marker's truth through the simulated camera's
        pose) and "" on hardware."""
        if self.has_camera():
            return self.GetSubsystemByName("camera").serial
        return "" if self.hardware else SIM_SERIAL

    def close(self) -> None:
        """Close the servo bus (hardware) and stop a device camera the station opened."""
        if self.hardware:
            self.GetSubsystemByName("servo_interface").close()
        if self.has_camera():
            self.GetSubsystemByName("camera").close()


def _add_sim_servos(builder, plant, models, scenario, true_robot, ctrl_robot):
    cfg: SimServos = scenario.servos
    servo = builder.AddSystem(SimServoInterface(
        true_robot, ctrl_robot, period_s=cfg.time_step_s,
        initial_position_rad=scenario.initial_position_rad,
        quantize=cfg.quantize_measured, acceleration_rad_s2=cfg.servo_acceleration_rad_s2,
        inertia_kgm2=cfg.feedforward_inertia_kgm2, delay_s=cfg.servo_delay_s))
    servo.set_name("servo_interface")
    builder.Connect(plant.get_state_output_port(models.arm), servo.GetInputPort("plant_state"))
    builder.Connect(servo.GetOutputPort("desired_state"),
                    plant.get_desired_state_input_port(models.arm))
    builder.Connect(servo.GetOutputPort("feedforward_torque"),
                    plant.get_actuation_input_port(models.arm))
    return servo


def make_station(scenario: Scenario, meshcat: Meshcat | None = None) -> "Station":
    """Build the Station described by `scenario` (which is not modified)."""
    scenario = copy.deepcopy(scenario)
    validate_scenario(scenario)
    ctrl_robot = controller_robot(scenario)
    hardware = isinstance(scenario.servos, IcsServos)
    # In simulation the plant is the true robot; on hardware it mirrors the
    # controller's model, driven by the measured positions -- in the loop with a
    # MirrorCamera, the emulated arm's true geometry, which the camera renders.
    mirror_true = hardware and isinstance(scenario.camera, MirrorCamera)
    plant_robot = ctrl_robot if hardware and not mirror_true else resolve_robot(
        scenario.true_robot)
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
    moving = scenario.opponent_motion.moving
    if moving and hardware and not mirror_true:
        raise ConfigError(
            f"`opponent_motion: {{profile: {scenario.opponent_motion.profile}}}` moves the "
            f"simulated opponent (the simulation's, or the mirror's in the loop with "
            f"`camera: !MirrorCamera`); the real station's opponent moves by itself: leave "
            f"`opponent_motion` out (profile still)")
    models = add_scene(plant, robot=plant_robot, camera_pose=scenario.camera_pose,
                       opponent=scenario.opponent, marker=scenario.calibration_marker,
                       moving_opponent=moving)
    if not hardware:
        cfg: SimServos = scenario.servos
        for i, name in enumerate(JOINT_NAMES):
            actuator = plant.GetJointActuatorByName(name, models.arm)
            actuator.set_controller_gains(PdControllerGains(p=cfg.position_gain[i],
                                                            d=cfg.damping_gain[i]))
    plant.Finalize()
    _set_default_positions(plant, models,
                           np.asarray(scenario.initial_position_rad) + plant_robot.offsets)

    if hardware:
        servo = add_ics_servo_interface(builder, scenario.servos, ctrl_robot)
        servo.set_name("servo_interface")
        plant_state = builder.AddSystem(ServoToTrueState(plant_robot))
        plant_state.set_name("servo_to_true_state")
        builder.Connect(servo.GetOutputPort("state_estimated"), plant_state.get_input_port(0))
        to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant,
                                                                    input_multibody_state=True))
        if moving:      # the mirror's opponent where the seeded profile has it
            motion = opponent_motion_source(builder, scenario.opponent_motion)
            whole = builder.AddNamedSystem("mirror_state", MirrorState(plant, models.arm,
                                                                       models.opponent))
            builder.Connect(plant_state.get_output_port(0), whole.GetInputPort("arm_state"))
            builder.Connect(motion.get_output_port(), whole.GetInputPort("opponent_state"))
            builder.Connect(whole.get_output_port(0), to_pose.get_input_port())
            builder.ExportOutput(motion.get_output_port(), "opponent_state")
        else:
            builder.Connect(plant_state.get_output_port(0), to_pose.get_input_port())
        builder.Connect(to_pose.get_output_port(),
                        scene_graph.get_source_pose_port(plant.get_source_id()))
        plant_state_port = plant_state.get_output_port(0)
    else:
        servo = _add_sim_servos(builder, plant, models, scenario, plant_robot, ctrl_robot)
        plant_state_port = plant.get_state_output_port(models.arm)
        builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
        if moving:
            add_opponent_motion(builder, plant, models.opponent, scenario.opponent_motion)

    builder.ExportInput(servo.GetInputPort("position"), "position")
    builder.ExportInput(servo.GetInputPort("free"), "free")
    builder.ExportInput(servo.GetInputPort("halt"), "halt")
    for name in ("position_commanded", "position_measured", "state_estimated", "status"):
        builder.ExportOutput(servo.GetOutputPort(name), name)
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant_state_port, "plant_state")

    if not hardware:
        monitor = builder.AddSystem(HitMonitor(scene_graph, plant,
                                               period_s=scenario.hit_check_period_s,
                                               max_force_n=scenario.max_contact_force_n))
        monitor.set_name("hit_monitor")
        builder.Connect(plant.get_contact_results_output_port(),
                        monitor.GetInputPort("contact_results"))
        builder.Connect(plant.get_body_poses_output_port(), monitor.GetInputPort("body_poses"))
        builder.Connect(plant.get_body_spatial_velocities_output_port(),
                        monitor.GetInputPort("body_spatial_velocities"))
        builder.ExportOutput(monitor.get_output_port(0), "contacts")

    if not isinstance(scenario.camera, NoCamera):
        add_camera_source(builder, scenario=scenario, scene_graph=scene_graph, models=models)

    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                       MeshcatVisualizerParams(role=Role.kIllustration))

    station = Station(builder, plant=plant, scene_graph=scene_graph, models=models,
                      scenario=scenario, controller_robot=ctrl_robot, plant_robot=plant_robot,
                      hardware=hardware)
    station.set_name("shunjun_station")
    if scenario.calibration:
        try:
            check_camera(load_calibration(scenario.calibration), station.camera_serial(),
                         f"calibration {scenario.calibration}")
        except Exception:
            station.close()
            raise
    return station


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
