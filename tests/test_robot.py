import math

import numpy as np
import pytest

from shunjun_drake.errors import ConfigError, JointLimitError, ModelFileError
from shunjun_drake.robot import (
    JOINT_NAMES,
    load_robot_params,
    named_robot,
    nominal,
    save_robot_params,
    seed_measured,
)


def test_named_instances_carry_the_seed_numbers():
    dut = seed_measured()
    np.testing.assert_allclose(dut.lengths3_m, [0.12435, 0.12345, 0.311703])
    np.testing.assert_allclose(dut.offsets, [0, 0.03636, -0.02826, 0.02369, -0.05309])
    np.testing.assert_allclose(nominal().lengths3_m, [0.117, 0.121, 0.337])
    np.testing.assert_allclose(nominal().offsets, np.zeros(5))


def test_limits_follow_the_seed_and_servo_data():
    dut = nominal()
    # Shoulder reaches straight behind; elbow folds to about 158 degrees.
    assert dut.upper[0] >= math.pi - 1e-9
    assert math.isclose(math.degrees(dut.upper[2]), 158.0)
    # 270 degrees of servo travel on every joint.
    np.testing.assert_allclose(np.degrees(dut.upper - dut.lower), [270.0] * 5)
    np.testing.assert_allclose(dut.velocity_limit, [3.81, 4.93, 4.93, 5.24, 5.24])
    np.testing.assert_allclose(dut.effort_limit, [5.26, 3.27, 1.96, 1.09, 1.09])


def test_yaml_round_trip(tmp_path):
    path = tmp_path / "robot.yaml"
    save_robot_params(seed_measured(), path)
    dut = load_robot_params(path)
    assert dut == seed_measured()
    assert not (tmp_path / "robot.yaml.tmp").exists()


@pytest.mark.parametrize("text, field", [
    ("upper_arm_m: abc", "upper_arm_m"),
    ("upper_arm_m: 5.0", "upper_arm_m"),
    ("joint_offsets_rad: [0, 0, 0]", "joint_offsets_rad"),
    ("velocity_limit_rad_s: [1, 1, -1, 1, 1]", "velocity_limit_rad_s[2]"),
    ("rotor_inertia_kgm2: [0.008, 0.004, -0.004, 0.002, 0.002]", "rotor_inertia_kgm2[2]"),
    ("position_lower_rad: [0.5, -1, -1, -1, -1]\nposition_upper_rad: [0.2, 1, 1, 1, 1]",
     "position_lower_rad[0]"),
])
def test_bad_yaml_names_the_field(text, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_robot_params(data=text)


def test_unknown_key_is_rejected():
    with pytest.raises(ConfigError, match="upper_arm_length"):
        load_robot_params(data="upper_arm_length: 0.12")


def test_missing_file_is_a_typed_error(tmp_path):
    with pytest.raises(ModelFileError, match="does not exist"):
        load_robot_params(tmp_path / "nope.yaml")


def test_unknown_robot_name_lists_choices():
    with pytest.raises(ConfigError, match="seed_measured"):
        named_robot("shunjun_v2")


def test_check_command_refuses_nan_and_out_of_limit():
    dut = nominal()
    with pytest.raises(JointLimitError, match=JOINT_NAMES[2]):
        dut.check_command([0, 0, float("nan"), 0, 0])
    with pytest.raises(JointLimitError, match="outside the limits"):
        dut.check_command([0, 0, 0, 0, 2.5])
    dut.check_command(np.zeros(5))


def test_replace_validates_and_copies():
    base = nominal()
    dut = base.replace(upper_arm_m=0.12)
    assert dut.upper_arm_m == 0.12 and base.upper_arm_m == 0.117
    with pytest.raises(ConfigError):
        base.replace(wrist_to_tip_m=-1.0)
