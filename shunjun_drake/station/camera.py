"""The scenario's camera in a diagram: add_camera_source (the station's) and make_camera_scene.

camera/ knows cameras only (a config, the pose X_WC, the scale error, a
seed); this module reads those from a Scenario and the scene's placement.
"""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from shunjun_drake.camera.config import NoCamera, SimCamera
from shunjun_drake.camera.distractors import add_distractors
from shunjun_drake.camera.sources import CAMERA_PORTS, CameraSource
from shunjun_drake.errors import ConfigError
from shunjun_drake.robot import JOINT_NAMES, resolve_robot
from shunjun_drake.scene.family import opponent_member
from shunjun_drake.scene.placement import SceneModels, add_scene
from shunjun_drake.station.scenario import Scenario


def add_camera_source(builder: DiagramBuilder, *, scenario: Scenario, scene_graph,
                      models: SceneModels) -> CameraSource:
    """Add the scenario's CameraSource to the builder and export its ports.

    Exports ``color_image``, ``depth_image``, ``confidence_image``,
    ``point_cloud_C``, ``camera_frame`` and ``X_WC`` (AbstractValue
    RigidTransform: the simulated camera's true pose, ground truth); a device
    camera also ``camera_status`` (camera/device.py's CameraStatus).
    """
    cfg = scenario.camera
    if isinstance(cfg, NoCamera):
        raise ConfigError("add_camera_source called with !NoCamera")
    if isinstance(cfg, SimCamera):
        cfg.validate("scenario `camera`")
        if scenario.opponent.member:  # the family member's arena light
            cfg = dataclasses.replace(cfg, light_intensity=cfg.light_intensity * opponent_member(
                scenario.opponent.member).light_scale)
        add_distractors(scene_graph, cfg.distractors, scenario.opponent.X_WO())
    camera = builder.AddNamedSystem("camera", CameraSource(
        cfg, scene_graph=scene_graph, X_WC=models.X_WC, scale=scenario.camera_pose.scale,
        random_seed=scenario.random_seed))
    if isinstance(cfg, SimCamera):
        builder.Connect(scene_graph.get_query_output_port(), camera.GetInputPort("query_object"))
    for name in CAMERA_PORTS + (("camera_status",) if camera.HasOutputPort("camera_status")
                                else ()):
        builder.ExportOutput(camera.GetOutputPort(name), name)
    x_wc = builder.AddNamedSystem("camera_X_WC", ConstantValueSource(
        AbstractValue.Make(RigidTransform(models.X_WC))))
    builder.ExportOutput(x_wc.get_output_port(), "X_WC")
    return camera


def make_camera_scene(scenario: Scenario, *, position_rad=None) -> tuple[Diagram, CameraSource]:
    """A light diagram of the scene and the scenario's camera, without servos.

    The arm is held at ``position_rad`` (servo angles, default the scenario's
    initial posture): gravity is off and nothing drives it, so time can
    advance for several frames. Exports the camera ports as
    :func:`add_camera_source` does. For snapshots, recordings and benchmarks.
    """
    robot = resolve_robot(scenario.true_robot)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
    models = add_scene(plant, robot=robot, camera_pose=scenario.camera_pose,
                       opponent=scenario.opponent, marker=scenario.calibration_marker)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    plant.Finalize()
    q = np.asarray(scenario.initial_position_rad if position_rad is None else position_rad,
                   float) + robot.offsets
    for i, name in enumerate(JOINT_NAMES):
        plant.GetJointByName(name, models.arm).set_default_angle(float(q[i]))
    camera = add_camera_source(builder, scenario=scenario, scene_graph=scene_graph, models=models)
    diagram = builder.Build()
    diagram.set_name("camera_scene")
    return diagram, camera
