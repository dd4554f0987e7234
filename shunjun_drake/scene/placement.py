"""Where things stand: the arm frame A in the world, the camera's mount, and add_scene.

World frame W: x toward the opponent, z up. The arm frame A sits on the
shoulder-pitch axis (x right, y down, z forward), the camera's optical frame C
is mounted in A (`CameraPose`), and the opponent stands at
`OpponentPlacement`. `add_scene` puts the generated models into a plant.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from shunjun_drake.resources import models_dir
from shunjun_drake.robot import JOINT_NAMES, RobotParams
from shunjun_drake.scene import models as scene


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
    parser.package_map().Add("shunjun_drake", str(models_dir()))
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


