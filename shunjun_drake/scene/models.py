"""Models of the scene: the arm (made from RobotParams), its stand and camera, the opponent.

World frame W: origin on the floor under our stand's centre, x toward the
opponent, y left, z up. The arm base frame A (kinematics.py) sits on the
shoulder-pitch axis with x right, y down, z forward. The opponent stands
`distance_m` (the rules' 50 cm) from our stand's centre, facing us.

The arm's SDFormat is generated from RobotParams, so a simulated *true* robot
whose lengths and offsets differ from the controller's model can be built;
`models/arm_<name>.sdf` are the generated files for the shipped robots (a
test keeps them current; `python -m shunjun_drake.scene.models` rewrites them).
"""


import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import UnitInertia

from shunjun_drake.errors import ModelFileError
from shunjun_drake.resources import models_dir
from shunjun_drake.robot import JOINT_AXES, JOINT_NAMES, RobotParams, named_robot
from shunjun_drake.rules import TARGET_KINDS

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


# --------------------------------------------------------------------------
# SDFormat helpers
def _pose(xyz, rpy=(0.0, 0.0, 0.0)) -> str:
    return "<pose>" + " ".join(f"{v:.9g}" for v in (*xyz, *rpy)) + "</pose>"


def _material(rgba) -> str:
    c = " ".join(f"{v:.3g}" for v in rgba)
    return f"<material><diffuse>{c}</diffuse><ambient>{c}</ambient></material>"


def _shape(kind: str, size) -> str:
    if kind == "box":
        return "<box><size>" + " ".join(f"{v:.9g}" for v in size) + "</size></box>"
    if kind == "cylinder":
        return f"<cylinder><radius>{size[0]:.9g}</radius><length>{size[1]:.9g}</length></cylinder>"
    if kind == "sphere":
        return f"<sphere><radius>{size[0]:.9g}</radius></sphere>"
    raise ValueError(kind)


@dataclass
class Part:
    """One shape of a body: a visual, optionally a collision, and its mass."""
    name: str
    kind: str                 # box | cylinder | sphere
    size: tuple               # box (x, y, z); cylinder (r, length along z); sphere (r,)
    xyz: tuple = (0.0, 0.0, 0.0)
    rpy: tuple = (0.0, 0.0, 0.0)
    rgba: tuple = (0.7, 0.7, 0.72, 1.0)
    mass_kg: float = 0.0
    collide: bool = True
    visual: bool = True
    # Coulomb friction of the collision geometry (None: Drake's default).
    friction: float | None = None

    def unit_inertia(self) -> UnitInertia:
        if self.kind == "box":
            return UnitInertia.SolidBox(*self.size)
        if self.kind == "cylinder":
            return UnitInertia.SolidCylinder(self.size[0], self.size[1], [0, 0, 1])
        return UnitInertia.SolidSphere(self.size[0])

    def sdf(self) -> str:
        out = []
        geom = f"<geometry>{_shape(self.kind, self.size)}</geometry>"
        pose = _pose(self.xyz, self.rpy)
        if self.visual:
            out.append(f'<visual name="{self.name}">{pose}{geom}{_material(self.rgba)}</visual>')
        if self.collide:
            props = ""
            if self.friction is not None:
                props = ("<drake:proximity_properties>"
                         f"<drake:mu_dynamic>{self.friction:.3g}</drake:mu_dynamic>"
                         f"<drake:mu_static>{self.friction:.3g}</drake:mu_static>"
                         "</drake:proximity_properties>")
            out.append(f'<collision name="{self.name}">{pose}{geom}{props}</collision>')
        return "".join(out)


def _inertial_sdf(parts: list[Part]) -> str:
    """Composite inertia of the parts' masses, about the body's CoM."""
    mass, moment, I_origin = 0.0, np.zeros(3), np.zeros((3, 3))
    for p in parts:
        if p.mass_kg <= 0:
            continue
        R = RollPitchYaw(p.rpy).ToRotationMatrix().matrix()
        G = p.unit_inertia().CopyToFullMatrix3()
        c = np.array(p.xyz, float)
        I_origin += p.mass_kg * (R @ G @ R.T + c @ c * np.eye(3) - np.outer(c, c))
        mass += p.mass_kg
        moment += p.mass_kg * c
    if mass == 0:
        return ""
    com = moment / mass
    I = I_origin - mass * (com @ com * np.eye(3) - np.outer(com, com))
    return (f"<inertial>{_pose(com)}<mass>{mass:.9g}</mass><inertia>"
            f"<ixx>{I[0,0]:.9g}</ixx><ixy>{I[0,1]:.9g}</ixy><ixz>{I[0,2]:.9g}</ixz>"
            f"<iyy>{I[1,1]:.9g}</iyy><iyz>{I[1,2]:.9g}</iyz><izz>{I[2,2]:.9g}</izz>"
            f"</inertia></inertial>")


def _link_sdf(name: str, parts: list[Part], pose_xml: str = "") -> str:
    return (f'<link name="{name}">{pose_xml}{_inertial_sdf(parts)}'
            + "".join(p.sdf() for p in parts) + "</link>")


# --------------------------------------------------------------------------
# The arm
ARM_MODEL_NAME = "shunjun_arm"
#: Arm body names in chain order; body n is the child of joint n.
ARM_BODIES = ("upper_arm_a", "upper_arm_b", "lower_arm_a", "lower_arm_b", "shinai")
#: Collision geometry names on the shinai body.
SHINAI_VALID = "shinai_valid"
SHINAI_OTHER = ("shinai_shaft", "hilt", "tsuba")
CALIBRATION_MARKER = "calibration_marker"
ALUMINIUM = (0.72, 0.74, 0.78, 1.0)
#: Friction of the resin shinai and of the targets' padding (an estimate; with
#: Drake's default of 1 a shinai pressed into a target could wedge there).
SHINAI_FRICTION = 0.2
TARGET_FRICTION = 0.3
SERVO_BLACK = (0.12, 0.12, 0.14, 1.0)
SHINAI_WHITE = (0.92, 0.9, 0.82, 1.0)
MARKER_GREEN = (0.1, 0.8, 0.25, 1.0)


def _arm_parts(params: RobotParams, marker: bool) -> list[list[Part]]:
    L = params.link_lengths_m
    r = 0.017
    bracket = 0.025  # kg per segment
    parts: list[list[Part]] = []
    # link 0: shoulder bracket to the upper-arm twist servo (KRS-4034HV, 62 g).
    parts.append([
        Part("upper_arm_a_link", "cylinder", (r, L[0]), (0, 0, L[0] / 2), rgba=ALUMINIUM,
             mass_kg=bracket),
        Part("twist1_servo", "box", (0.031, 0.021, 0.041), (0, 0, L[0] - 0.0205),
             rgba=SERVO_BLACK, mass_kg=0.062),
    ])
    # link 1: upper arm to the elbow servo (KRS-4033HV, 61.4 g) at the elbow axis.
    parts.append([
        Part("upper_arm_b_link", "cylinder", (r, L[1]), (0, 0, L[1] / 2), rgba=ALUMINIUM,
             mass_kg=bracket),
        Part("elbow_servo", "box", (0.041, 0.021, 0.031), (0, 0, L[1]), rgba=SERVO_BLACK,
             mass_kg=0.0614),
    ])
    # link 2: forearm to the forearm twist servo (KRS-3304, 45 g).
    parts.append([
        Part("lower_arm_a_link", "cylinder", (r * 0.9, L[2]), (0, 0, L[2] / 2),
             rgba=ALUMINIUM, mass_kg=bracket),
        Part("twist3_servo", "box", (0.02, 0.033, 0.036), (0, 0, L[2] - 0.018),
             rgba=SERVO_BLACK, mass_kg=0.045),
    ])
    # link 3: forearm to the wrist servo (KRS-3304, 45 g) at the wrist axis.
    parts.append([
        Part("lower_arm_b_link", "cylinder", (r * 0.9, L[3]), (0, 0, L[3] / 2),
             rgba=ALUMINIUM, mass_kg=bracket),
        Part("wrist_servo", "box", (0.036, 0.02, 0.033), (0, 0, L[3]), rgba=SERVO_BLACK,
             mass_kg=0.045),
    ])
    # link 4: hilt, tsuba and shinai; the valid part is the last valid_part_m.
    L4, v, rs = L[4], params.valid_part_m, params.shinai_radius_m
    shaft_start = 0.06
    shinai = [
        Part("hilt", "cylinder", (0.014, 0.05), (0, 0, 0.025), rgba=(0.3, 0.2, 0.15, 1),
             mass_kg=0.025),
        Part("tsuba", "cylinder", (0.035, 0.005), (0, 0, 0.0525), rgba=(0.1, 0.1, 0.1, 1),
             mass_kg=0.015),
        Part("shinai_shaft", "cylinder", (rs, L4 - v - shaft_start),
             (0, 0, (shaft_start + L4 - v) / 2), rgba=SHINAI_WHITE,
             mass_kg=0.06 * (L4 - v - shaft_start) / (L4 - shaft_start),
             friction=SHINAI_FRICTION),
        Part(SHINAI_VALID, "cylinder", (rs, v), (0, 0, L4 - v / 2),
             rgba=(0.95, 0.93, 0.86, 1), mass_kg=0.06 * v / (L4 - shaft_start),
             friction=SHINAI_FRICTION),
    ]
    if marker:
        shinai.append(Part(CALIBRATION_MARKER, "sphere", (0.015,), (0, 0, L4),
                           rgba=MARKER_GREEN, mass_kg=0.005, collide=False))
    parts.append(shinai)
    return parts


def arm_sdf(params: RobotParams, *, marker: bool = False,
            model_name: str = ARM_MODEL_NAME) -> str:
    """SDFormat of the arm with params' lengths, limits and zero offsets.

    The model's joints are the *true* joint angles; their limits are the servo
    limits shifted by the offsets (true = servo + offset). Body n's frame sits
    at joint n with the orientation R_{n+1} of kinematics.py; the tip is at
    (0, 0, L4) in the `shinai` body. The root body `arm_base` is frame A.
    """
    params.validate()
    L = params.link_lengths_m
    links = ['<link name="arm_base"><inertial><mass>0.001</mass><inertia><ixx>1e-7</ixx>'
             '<iyy>1e-7</iyy><izz>1e-7</izz><ixy>0</ixy><ixz>0</ixz><iyz>0</iyz>'
             '</inertia></inertial></link>']
    joints = []
    parents = ("arm_base",) + ARM_BODIES[:-1]
    parent_len = (0.0,) + tuple(L[:4])
    for n, (body, parts) in enumerate(zip(ARM_BODIES, _arm_parts(params, marker))):
        pose = f'<pose relative_to="{parents[n]}">0 0 {parent_len[n]:.9g} 0 0 0</pose>'
        links.append(_link_sdf(body, parts, pose))
        axis = {"x": "1 0 0", "z": "0 0 1"}[JOINT_AXES[n]]
        lo = params.lower[n] + params.offsets[n]
        hi = params.upper[n] + params.offsets[n]
        joints.append(
            f'<joint name="{JOINT_NAMES[n]}" type="revolute"><parent>{parents[n]}</parent>'
            f"<child>{body}</child><axis><xyz>{axis}</xyz>"
            f"<limit><lower>{lo:.9g}</lower><upper>{hi:.9g}</upper>"
            f"<effort>{params.effort_limit[n]:.9g}</effort>"
            f"<velocity>{params.velocity_limit[n] * 1.25:.9g}</velocity></limit>"
            f"<dynamics><damping>0.01</damping></dynamics></axis></joint>")
    return (f'<?xml version="1.0"?>\n<!-- generated by shunjun_drake.scene.models.arm_sdf from robot '
            f'`{params.name}`; do not edit -->\n<sdf version="1.9"><model name="{model_name}">'
            + "".join(links) + "".join(joints) + "</model></sdf>\n")


# --------------------------------------------------------------------------
# The opponent
@dataclass
class OpponentPlacement:
    """Where the opponent stands, relative to our stand's centre."""
    # Distance from our stand's centre to the opponent's centre along x [m]
    # (the rules: 50 cm between the robots).
    distance_m: float = 0.50
    # Sideways offset, + to our left [m].
    lateral_m: float = 0.0
    # Height offset of the whole opponent [m].
    height_m: float = 0.0
    # Turn about the vertical, 0 = facing us [deg].
    yaw_deg: float = 0.0

    def X_WO(self) -> RigidTransform:
        """Opponent frame O (x toward us, z up) in W."""
        return RigidTransform(RollPitchYaw(0, 0, math.pi + math.radians(self.yaw_deg)),
                              [self.distance_m, self.lateral_m, self.height_m])


OPPONENT_MODEL_NAME = "opponent"
#: Valid targets on the opponent: geometry name -> technique-facing kind.
OPPONENT_OBSTACLES = ("body", "neck", "post", "base", "forearm", "shinai", "tsuba")
TARGET_RGBA = {"men": (0.85, 0.08, 0.08, 1.0), "kote": (0.95, 0.82, 0.08, 1.0),
               "do": (0.08, 0.22, 0.85, 1.0)}


def opponent_file() -> Path:
    path = models_dir() / "opponent.sdf"
    if not path.is_file():
        raise ModelFileError(f"opponent model {path} is missing; reinstall the package from "
                             f"its git checkout (models/ must sit beside shunjun_drake/)")
    return path


def model_file(name: str) -> Path:
    path = models_dir() / name
    if not path.is_file():
        raise ModelFileError(f"model file {path} is missing; run `python -m shunjun_drake.scene.models` "
                             f"to regenerate generated models, or restore it from git")
    return path


def _static_model_sdf(model_name: str, body: str, parts: list[Part], comment: str) -> str:
    return (f'<?xml version="1.0"?>\n<!-- {comment}; generated by shunjun_drake.scene.models -->\n'
            f'<sdf version="1.9"><model name="{model_name}">'
            + _link_sdf(body, parts) + "</model></sdf>\n")


GREY = (0.55, 0.55, 0.57, 1.0)
MDF = (0.62, 0.48, 0.32, 1.0)


def _along(d) -> tuple:
    """rpy that turns a shape's z axis onto direction d."""
    R = RotationMatrix.MakeFromOneVector(np.asarray(d, float), 2)
    return tuple(RollPitchYaw(R).vector())


#: The shipped opponent's targets, the one place their sizes are written [m]:
#: men a sphere, kote and do cylinders (kote across the forearm, do upright).
MEN_RADIUS_M = 0.045
KOTE_RADIUS_M = 0.022
KOTE_LENGTH_M = 0.06
DO_RADIUS_M = 0.04
DO_LENGTH_M = 0.12

#: Opponent's own shinai: from its kote forward (toward us), to its right and down.
_OPP_SHINAI_DIR = np.array([0.844, -0.298, -0.447]) / np.linalg.norm([0.844, -0.298, -0.447])
_OPP_KOTE = np.array([0.13, -0.09, 0.24])


def opponent_parts() -> list[Part]:
    """The opponent in its frame O (origin on the floor at its centre, x toward us, z up)."""
    d = _OPP_SHINAI_DIR
    tsuba_c = _OPP_KOTE + 0.065 * d
    shinai_len = 0.22
    shinai_c = tsuba_c + (0.005 + shinai_len / 2) * d
    return [
        Part("base", "box", (0.20, 0.20, 0.012), (0, 0, 0.006), rgba=(0.35, 0.35, 0.37, 1),
             mass_kg=1.0),
        Part("post", "cylinder", (0.03, 0.09), (0, 0, 0.057), rgba=GREY, mass_kg=0.2),
        Part("body", "box", (0.10, 0.14, 0.20), (0, 0, 0.20), rgba=GREY, mass_kg=0.8),
        Part("neck", "cylinder", (0.02, 0.05), (0.01, 0, 0.325), rgba=GREY, mass_kg=0.05),
        Part("men", "sphere", (MEN_RADIUS_M,), (0.035, 0, 0.38), rgba=TARGET_RGBA["men"],
             mass_kg=0.1, friction=TARGET_FRICTION),
        Part("do", "cylinder", (DO_RADIUS_M, DO_LENGTH_M), (0.085, 0, 0.20), rgba=TARGET_RGBA["do"],
             mass_kg=0.1, friction=TARGET_FRICTION),
        Part("forearm", "box", (0.11, 0.025, 0.025), (0.045, -0.09, 0.24), rgba=GREY,
             mass_kg=0.1),
        Part("kote", "cylinder", (KOTE_RADIUS_M, KOTE_LENGTH_M), tuple(_OPP_KOTE), (0, math.pi / 2, 0),
             rgba=TARGET_RGBA["kote"], mass_kg=0.05, friction=TARGET_FRICTION),
        Part("tsuba", "cylinder", (0.035, 0.006), tuple(tsuba_c), _along(d),
             rgba=(0.1, 0.1, 0.1, 1), mass_kg=0.02),
        Part("shinai", "cylinder", (0.011, shinai_len), tuple(shinai_c), _along(d),
             rgba=SHINAI_WHITE, mass_kg=0.06),
    ]


def opponent_target_centres_O() -> dict[str, np.ndarray]:
    """True centres of the valid targets in O [m] (ground truth for perception)."""
    return {p.name: np.array(p.xyz) for p in opponent_parts() if p.name in TARGET_KINDS}


def stand_parts() -> list[Part]:
    """Our stand in W: floor, MDF base, shoulder post and servo, camera post."""
    return [
        Part("floor", "box", (1.6, 1.2, 0.01), (0.2, 0, -0.005), rgba=(0.33, 0.36, 0.33, 1),
             mass_kg=0.0),
        Part("base_plate", "box", (0.30, 0.24, 0.012), (-0.04, 0.02, 0.006), rgba=MDF,
             mass_kg=0.95),
        Part("shoulder_post", "box", (0.05, 0.04, 0.27), (0.06, 0.055, 0.147), rgba=MDF,
             mass_kg=0.35),
        Part("shoulder_servo", "box", (0.06, 0.03, 0.045), (0.06, 0.05, 0.30),
             rgba=SERVO_BLACK, mass_kg=0.10),
        Part("camera_post", "box", (0.02, 0.02, 0.43), (-0.132, 0.088, 0.227), rgba=MDF,
             mass_kg=0.15),
        Part("suction_cup", "cylinder", (0.05, 0.03), (-0.04, 0.02, 0.027),
             rgba=(0.2, 0.2, 0.25, 1), mass_kg=0.25),
    ]


def camera_parts() -> list[Part]:
    """The DS325 body in the optical frame C (behind the lens, so it never self-occludes)."""
    return [Part("ds325", "box", (0.105, 0.025, 0.03), (0, 0, -0.016), rgba=(0.15, 0.15, 0.15, 1),
                 mass_kg=0.10)]


def generated_models() -> dict[str, str]:
    """File name under models/ -> SDFormat text, for every generated model."""
    files = {f"arm_{name}.sdf": arm_sdf(named_robot(name)) for name in ("nominal", "seed_measured")}
    files.update({
        "opponent.sdf": _static_model_sdf(OPPONENT_MODEL_NAME, "opponent_body",
                                          opponent_parts(), "the opponent robot, frame O"),
        "stand.sdf": _static_model_sdf("stand", "stand_body", stand_parts(),
                                       "our stand, floor and camera post, frame W"),
        "camera.sdf": _static_model_sdf("camera", "camera_body", camera_parts(),
                                        "the DS325 ToF camera, optical frame C"),
    })
    return files


def write_generated_models() -> list[Path]:
    """Rewrite every generated model file under models/."""
    out = []
    for name, text in generated_models().items():
        path = models_dir() / name
        path.write_text(text)
        out.append(path)
    return out


if __name__ == "__main__":
    for p in write_generated_models():
        print(p)
