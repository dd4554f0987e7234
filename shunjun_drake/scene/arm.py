"""The arm's model, made from RobotParams: its bodies, servos, shinai and calibration marker.

The SDFormat is generated, so a simulated *true* robot whose lengths and
offsets differ from the controller's model can be built; `models/arm_<name>.sdf`
are the files generated for the shipped robots (scene/models.py).
"""

from shunjun_drake.robot import JOINT_AXES, JOINT_NAMES, RobotParams
from shunjun_drake.scene.parts import (
    ALUMINIUM,
    MARKER_GREEN,
    SERVO_BLACK,
    SHINAI_WHITE,
    Part,
    link_sdf,
)

ARM_MODEL_NAME = "shunjun_arm"
#: Arm body names in chain order; body n is the child of joint n.
ARM_BODIES = ("upper_arm_a", "upper_arm_b", "lower_arm_a", "lower_arm_b", "shinai")
#: Collision geometry names on the shinai body.
SHINAI_VALID = "shinai_valid"
SHINAI_OTHER = ("shinai_shaft", "hilt", "tsuba")
#: The green calibration sphere on the shinai tip (visual only) and its radius [m].
CALIBRATION_MARKER = "calibration_marker"
MARKER_RADIUS_M = 0.015
#: Friction of the resin shinai (an estimate; with Drake's default of 1 a
#: shinai pressed into a target could wedge there).
SHINAI_FRICTION = 0.2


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
        shinai.append(Part(CALIBRATION_MARKER, "sphere", (MARKER_RADIUS_M,), (0, 0, L4),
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
        links.append(link_sdf(body, parts, pose))
        axis = {"x": "1 0 0", "z": "0 0 1"}[JOINT_AXES[n]]
        lo = params.lower[n] + params.offsets[n]
        hi = params.upper[n] + params.offsets[n]
        joints.append(
            f'<joint name="{JOINT_NAMES[n]}" type="revolute"><parent>{parents[n]}</parent>'
            f"<child>{body}</child><axis><xyz>{axis}</xyz>"
            f"<limit><lower>{lo:.9g}</lower><upper>{hi:.9g}</upper>"
            f"<effort>{params.effort_limit[n]:.9g}</effort>"
            f"<velocity>{params.velocity_limit[n] * 1.25:.9g}</velocity></limit>"
            f"<dynamics><damping>0.01</damping></dynamics></axis>"
            f"<drake:rotor_inertia>{params.rotor_inertia_kgm2[n]:.9g}</drake:rotor_inertia>"
            f"<drake:gear_ratio>1</drake:gear_ratio></joint>")
    return (f'<?xml version="1.0"?>\n<!-- the arm of robot `{params.name}`, generated by '
            f'shunjun_drake.scene.arm.arm_sdf; do not edit: `python -m shunjun_drake.scene` '
            f'regenerates models/ -->\n<sdf xmlns:drake="http://drake.mit.edu" version="1.9">'
            f'<model name="{model_name}">'
            + "".join(links) + "".join(joints) + "</model></sdf>\n")
