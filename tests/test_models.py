"""The shipped models load in Drake, stay in step with RobotParams, and weigh what the seed says."""
import numpy as np
import pytest
from pydrake.multibody.parsing import LoadModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import MultibodyPlant

from shunjun_drake import scene
from shunjun_drake.errors import ModelFileError
from shunjun_drake.resources import models_dir
from shunjun_drake.robot import nominal, seed_measured
from shunjun_drake.scene.placement import CameraPose, add_scene


def test_generated_model_files_are_current():
    for name, text in scene.generated_models().items():
        assert (models_dir() / name).read_text() == text, (
            f"models/{name} is stale: run `python -m shunjun_drake.scene`")


@pytest.mark.parametrize("name", ["arm_nominal.sdf", "arm_seed_measured.sdf", "stand.sdf",
                                  "camera.sdf", "opponent.sdf"])
def test_each_model_file_parses(name):
    plant = MultibodyPlant(0.0)
    models = Parser(plant).AddModels(str(models_dir() / name))
    assert len(models) == 1


def test_directives_build_the_same_scene_as_add_scene():
    def poses(plant):
        plant.Finalize()
        ctx = plant.CreateDefaultContext()
        return {plant.get_body(i).name():
                plant.EvalBodyPoseInWorld(ctx, plant.get_body(i)).GetAsMatrix4()
                for i in plant.GetBodyIndices(plant.GetModelInstanceByName("opponent"))
                + plant.GetBodyIndices(plant.GetModelInstanceByName("camera"))}
    a = MultibodyPlant(0.0)
    parser = Parser(a)
    parser.package_map().Add("shunjun_drake", str(models_dir()))
    ProcessModelDirectives(LoadModelDirectives(str(models_dir() / "shunjun.dmd.yaml")),
                           a, parser)
    b = MultibodyPlant(0.0)
    add_scene(b, robot=seed_measured(), camera_pose=CameraPose(),
              opponent=scene.OpponentPlacement())
    pa, pb = poses(a), poses(b)
    assert pa.keys() == pb.keys()
    for k in pa:
        np.testing.assert_allclose(pa[k], pb[k], atol=1e-6, err_msg=k)


def test_robot_weighs_about_2_3_kg_and_arm_follows_params():
    plant = MultibodyPlant(0.0)
    models = add_scene(plant, robot=seed_measured(), opponent=None)
    plant.Finalize()
    ctx = plant.CreateDefaultContext()
    total = sum(plant.CalcTotalMass(ctx, [m]) for m in (models.arm, models.stand, models.camera))
    assert 2.1 < total < 2.5
    arm = plant.CalcTotalMass(ctx, [models.arm])
    assert 0.35 < arm < 0.5  # servos.md: about 0.41 kg moving
    # The joint limits in the model are the servo limits shifted by the true offsets.
    elbow = plant.GetJointByName("elbow_pitch", models.arm)
    r = seed_measured()
    np.testing.assert_allclose(elbow.position_upper_limits(), [r.upper[2] + r.offsets[2]])


def test_shinai_valid_part_is_its_own_geometry():
    sdf = scene.arm_sdf(nominal())
    assert f'<collision name="{scene.SHINAI_VALID}">' in sdf
    r = nominal()
    # The valid part is the last 10 cm and ends at the tip.
    assert f"<length>{r.valid_part_m:.9g}</length>" in sdf


def test_opponent_carries_targets_in_the_rules_colours():
    parts = {p.name: p for p in scene.opponent_parts()}
    assert parts["men"].rgba[0] > 0.8 and parts["men"].rgba[1] < 0.2      # red
    assert parts["kote"].rgba[0] > 0.8 and parts["kote"].rgba[1] > 0.7    # yellow
    assert parts["do"].rgba[2] > 0.8 and parts["do"].rgba[0] < 0.2        # blue
    for name in scene.OPPONENT_OBSTACLES:
        assert name in parts
    # 50 cm between the robots' centres.
    assert scene.OpponentPlacement().distance_m == 0.5


def test_missing_model_file_is_a_typed_error():
    with pytest.raises(ModelFileError, match="missing"):
        scene.model_file("no_such_model.sdf")
