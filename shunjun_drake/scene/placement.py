"""Where things stand: the arm frame A in the world, the camera's mount, and add_scene.

World frame W: origin on the floor under our stand's centre, x toward the
opponent, y left, z up. The arm frame A (kinematics.py) sits on the
shoulder-pitch axis (x right, y down, z forward), the camera's optical frame C
is mounted in A (`CameraPose`, by default the seed's pose), and the opponent
stands at `OpponentPlacement`. `add_scene` puts the generated models into a
plant.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame

from shunjun_drake.config import spec
from shunjun_drake.resources import models_dir
from shunjun_drake.robot import JOINT_NAMES, RobotParams
from shunjun_drake.scene.arm import arm_sdf
from shunjun_drake.scene.family import OpponentSpec, opponent_member
from shunjun_drake.scene.models import model_file, opponent_file
from shunjun_drake.scene.motion import add_motion_actuators, moving_opponent_sdf
from shunjun_drake.scene.opponent import OPPONENT_MODEL_NAME, OpponentPlacement

#: Shoulder-pitch axis in W [m].
P_W_SHOULDER = np.array([0.06, 0.0, 0.30])
#: Rotation from A (x right, y down, z forward) to W (x forward, y left, z up).
R_WA = RotationMatrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
X_WA = RigidTransform(R_WA, P_W_SHOULDER)

#: The seed's camera-to-arm map (DESIGN.md), factored: S R with S = diag(1, s_y, s_z).
SEED_SR = np.array([[0.9793281, 0.0655680, 0.1913563],
                    [-0.0664952, 1.0027907, -0.0032941],
                    [-0.1914953, -0.0094680, 0.9832837]])
SEED_T_C = np.array([0.13355, 0.16149, 0.16974])


def factor_scaled_rotation(SR: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split S R (S diagonal, R a rotation) into (scales (3,), R) by row norms."""
    s = np.linalg.norm(SR, axis=1)
    u, _, vt = np.linalg.svd(SR / s[:, None])
    return s, u @ vt


SEED_SCALE, SEED_R_CA = factor_scaled_rotation(SEED_SR)


def seed_X_AC() -> RigidTransform:
    """The seed camera's pose in A: p_C = R_CA p_A + t, so X_AC = (R^T, -R^T t)."""
    X_CA = RigidTransform(RotationMatrix(SEED_R_CA), SEED_T_C)
    return X_CA.inverse()


@dataclass
class CameraPose:
    """The camera's optical frame C in the arm frame A (x right, y down, z forward).

    Ranges: mounted within 1 m of the shoulder, angles within one turn, and the
    per-axis scale within (0.5, 2) as a calibration's.
    """
    # Position of C's origin in A [m].
    xyz_m: list[float] = field(
        default_factory=lambda: [float(v) for v in seed_X_AC().translation()],
        metadata=spec(-1, 1, "m", n=3))
    # Orientation of C in A as roll, pitch, yaw [deg].
    rpy_deg: list[float] = field(default_factory=lambda: [
        float(v) for v in np.degrees(RollPitchYaw(seed_X_AC().rotation()).vector())],
        metadata=spec(-360, 360, "deg", n=3))
    # The camera's per-axis scale error on (x, y, z) of measured points (DESIGN.md's S).
    scale: list[float] = field(default_factory=lambda: [float(v) for v in SEED_SCALE],
                               metadata=spec(0.5, 2, n=3, lo_open=True, hi_open=True))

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
              opponent: OpponentPlacement | None = None,
              marker: bool = False, moving_opponent: bool = False,
              opponent_spec: OpponentSpec | None = None,
              opponent_frame: str | None = None) -> SceneModels:
    """Add the arm (from `robot`), stand, camera and opponent to `plant` (not finalized).

    `opponent=None` leaves the opponent out (e.g. a planning plant that models
    obstacles itself); its `member` picks the robot (0: models/opponent.sdf,
    else the family member's generated model); `opponent_spec`, when given, is the
    robot standing there instead (e.g. scene/measured.py's model of what was seen).
    `moving_opponent` puts it on its four PD-actuated joints (scene/motion.py) instead
    of welding it. `opponent_frame`, when given, names a FixedOffsetFrame on the world
    at the opponent's placement that a welded opponent is welded to instead of the
    world: its pose is a parameter of each context (FixedOffsetFrame.SetPoseInParentFrame),
    so the opponent moves with a context change, not a new plant.
    """
    camera_pose = camera_pose or CameraPose()
    parser = Parser(plant)
    parser.package_map().Add("shunjun_drake", str(models_dir()))
    (arm,) = parser.AddModelsFromString(arm_sdf(robot, marker=marker), "sdf")
    (stand,) = parser.AddModels(str(model_file("stand.sdf")))
    (camera,) = parser.AddModels(str(model_file("camera.sdf")))
    X_WC = X_WA @ camera_pose.X_AC()
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("arm_base", arm), X_WA)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("stand_body", stand))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("camera_body", camera), X_WC)
    opp = None
    if opponent is not None:
        if moving_opponent:
            spec = opponent_spec or opponent_member(opponent.member)
            (opp,) = parser.AddModelsFromString(moving_opponent_sdf(
                OPPONENT_MODEL_NAME, spec.parts, f"opponent family member {opponent.member}"),
                "sdf")
            plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("opponent_root", opp),
                             opponent.X_WO())
            if plant.time_step() > 0:     # a geometry-only mirror is never simulated
                add_motion_actuators(plant, opp)
        elif opponent_spec is not None:
            (opp,) = parser.AddModelsFromString(opponent_spec.sdf(), "sdf")
        elif opponent.member == 0:
            (opp,) = parser.AddModels(str(opponent_file()))
        else:
            (opp,) = parser.AddModelsFromString(opponent_member(opponent.member).sdf(), "sdf")
        if not moving_opponent and opponent_frame is not None:
            parent = plant.AddFrame(FixedOffsetFrame(opponent_frame, plant.world_frame(),
                                                     opponent.X_WO()))
            plant.WeldFrames(parent, plant.GetFrameByName("opponent_body", opp))
        elif not moving_opponent:
            plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("opponent_body", opp),
                             opponent.X_WO())
    return SceneModels(arm, stand, camera, opp, X_WA, X_WC)


def arm_joint_indices(plant: MultibodyPlant, arm) -> list:
    return [plant.GetJointByName(n, arm).index() for n in JOINT_NAMES]


def target_centre_A(kind: str, placement: OpponentPlacement) -> np.ndarray:
    """True centre of one of the opponent's targets in the arm frame A [m] (its member's)."""
    p_O = opponent_member(placement.member).target_centres_O()[kind]
    return (X_WA.inverse() @ placement.X_WO()) @ p_O
