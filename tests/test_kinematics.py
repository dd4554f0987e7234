import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.multibody.plant import MultibodyPlant
from pydrake.symbolic import Evaluate, Expression, Variable

from shunjun_drake import scene
from shunjun_drake.kinematics import forward_kinematics, tip_and_jacobians, tip_jacobian, tip_position
from shunjun_drake.robot import JOINT_NAMES, nominal, seed_measured
from shunjun_drake.scene.placement import add_scene


def _plant(robot):
    plant = MultibodyPlant(0.0)
    models = add_scene(plant, robot=robot, opponent=None)
    plant.Finalize()
    return plant, models


@pytest.mark.parametrize("robot", [nominal(), seed_measured()], ids=lambda r: r.name)
def test_fk_equals_the_multibody_plant(robot, rng):
    plant, models = _plant(robot)
    context = plant.CreateDefaultContext()
    shinai = plant.GetBodyByName("shinai", models.arm)
    bodies = [plant.GetBodyByName(b, models.arm) for b in scene.ARM_BODIES]
    X_AW = scene.X_WA.inverse()
    L4 = robot.wrist_to_tip_m
    Q = rng.uniform(robot.lower, robot.upper, size=(1000, 5))
    p_fk, R_fk = forward_kinematics(Q, robot.link_lengths_m, robot.offsets)
    worst = 0.0
    for k, q in enumerate(Q):
        plant.SetPositions(context, models.arm, q + robot.offsets)
        X_WS = plant.EvalBodyPoseInWorld(context, shinai)
        tip = X_AW @ (X_WS @ np.array([0, 0, L4]))
        worst = max(worst, np.max(np.abs(tip - p_fk[k, 5])))
        for n, body in enumerate(bodies):  # every joint position and link frame
            X_AB = X_AW @ plant.EvalBodyPoseInWorld(context, body)
            np.testing.assert_allclose(X_AB.translation(), p_fk[k, n], atol=1e-9)
            np.testing.assert_allclose(X_AB.rotation().matrix(), R_fk[k, n + 1], atol=1e-9)
    assert worst < 1e-9


def test_moving_the_twist_split_leaves_the_tip_unchanged(rng):
    base = seed_measured()
    Q = rng.uniform(base.lower, base.upper, size=(200, 5))
    tips = [tip_position(Q, base.replace(upper_twist_fraction=f, lower_twist_fraction=g)
                         .link_lengths_m, base.offsets)
            for f, g in [(0.1, 0.9), (0.5, 0.5), (0.9, 0.1)]]
    np.testing.assert_allclose(tips[0], tips[1], atol=1e-12)
    np.testing.assert_allclose(tips[0], tips[2], atol=1e-12)
    # ... and the 3-sum form gives the same tip.
    np.testing.assert_allclose(tips[0], tip_position(Q, base.lengths3_m, base.offsets), atol=1e-12)


def test_the_slides_fixed_axis_form_would_not_drop_the_split():
    """Why the moving-axis form: with the product the other way round the split matters."""
    def fixed_axis_tip(q, L):
        from shunjun_drake.kinematics import _axis_rotation
        R, p = np.eye(3), np.zeros(3)
        for n, axis in enumerate("xzxzx"):
            R = _axis_rotation(axis, np.array(q[n])) @ R
            p = p + L[n] * R[:, 2]
        return p
    q = [0.4, 0.7, 0.9, -0.5, 0.3]
    a = fixed_axis_tip(q, [0.02, 0.10, 0.06, 0.06, 0.3])
    b = fixed_axis_tip(q, [0.10, 0.02, 0.06, 0.06, 0.3])
    assert np.linalg.norm(a - b) > 0.01


def test_autodiff_gradient_matches_the_jacobian(rng):
    robot = seed_measured()
    q = rng.uniform(robot.lower, robot.upper)
    q_ad = InitializeAutoDiff(q).ravel()
    tip = tip_position(q_ad, robot.lengths3_m, robot.offsets)
    np.testing.assert_allclose(ExtractValue(tip).ravel(),
                               tip_position(q, robot.lengths3_m, robot.offsets), atol=1e-15)
    J = tip_jacobian(q, robot.lengths3_m, robot.offsets)
    np.testing.assert_allclose(ExtractGradient(tip), J, atol=1e-12)
    # Finite differences agree too.
    eps = 1e-7
    J_fd = np.stack([(tip_position(q + eps * e, robot.lengths3_m, robot.offsets)
                      - tip_position(q - eps * e, robot.lengths3_m, robot.offsets)) / (2 * eps)
                     for e in np.eye(5)], axis=1)
    np.testing.assert_allclose(J, J_fd, atol=1e-7)


def test_length_jacobian_matches_finite_differences(rng):
    robot = seed_measured()
    Q = rng.uniform(robot.lower, robot.upper, size=(7, 5))
    tip, J_q, J_len = tip_and_jacobians(Q, robot.lengths3_m, robot.offsets)
    eps = 1e-7
    for i in range(3):
        dl = np.zeros(3)
        dl[i] = eps
        fd = (tip_position(Q, robot.lengths3_m + dl, robot.offsets)
              - tip_position(Q, robot.lengths3_m - dl, robot.offsets)) / (2 * eps)
        np.testing.assert_allclose(J_len[..., i], fd, atol=1e-8)
    np.testing.assert_allclose(J_q, tip_jacobian(Q, robot.lengths3_m, robot.offsets), atol=1e-15)


def test_symbolic_expression_evaluates_to_the_float_result():
    robot = seed_measured()
    qs = [Variable(f"q{i}") for i in range(5)]
    tip = tip_position(np.array([Expression(v) for v in qs]), robot.lengths3_m, robot.offsets)
    q = np.array([0.3, -0.2, 1.1, 0.4, -0.6])
    env = dict(zip(qs, q))
    value = np.array([Evaluate(np.array([e]), env)[0, 0] for e in tip])
    np.testing.assert_allclose(value, tip_position(q, robot.lengths3_m, robot.offsets), atol=1e-14)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="5 joint angles"):
        forward_kinematics(np.zeros(4), nominal().lengths3_m)
    with pytest.raises(ValueError, match="lengths"):
        forward_kinematics(np.zeros(5), [0.1, 0.2])


def test_zero_pose_points_straight_forward():
    robot = nominal()
    np.testing.assert_allclose(tip_position(np.zeros(5), robot.lengths3_m),
                               [0, 0, robot.reach_m], atol=1e-15)
    assert len(JOINT_NAMES) == 5


def test_compiled_fk_equals_the_numpy_product(rng):
    """The float fast path (numba) gives the generic moving-axis product to rounding,
    for one posture and for a batch."""
    robot = seed_measured()
    Q = rng.uniform(-3, 3, size=(200, 5))
    p, R = forward_kinematics(Q, robot.link_lengths_m, robot.offsets)
    # long double takes the generic numpy path
    pg, Rg = forward_kinematics(Q.astype(np.longdouble),
                                np.asarray(robot.link_lengths_m, np.longdouble),
                                np.asarray(robot.offsets, np.longdouble))
    np.testing.assert_allclose(p, pg.astype(float), atol=1e-14)
    np.testing.assert_allclose(R, Rg.astype(float), atol=1e-14)
    p1, R1 = forward_kinematics(Q[7], robot.link_lengths_m, robot.offsets)
    assert p1.shape == (6, 3) and R1.shape == (6, 3, 3)
    np.testing.assert_array_equal(p1, p[7])
