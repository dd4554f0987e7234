# Model directives of the default simulated scene (the seed_measured arm, the
# stand, the camera at the seed's pose, the opponent 50 cm away). The station
# builds the same scene in code (shunjun_drake.scene.placement.add_scene) so that
# the arm can follow any RobotParams; this file is for Drake's own tools, e.g.
#   ROS_PACKAGE_PATH=models python -m pydrake.visualization.model_visualizer \
#     package://shunjun_drake/shunjun.dmd.yaml
# (package.xml names this folder; installed, it is shunjun_drake.resources.models_dir()).
# tests/test_models.py checks it matches add_scene.
directives:
- add_model:
    name: shunjun_arm
    file: package://shunjun_drake/arm_seed_measured.sdf
- add_weld:
    parent: world
    child: shunjun_arm::arm_base
    X_PC:
      translation: [0.06, 0.0, 0.30]
      rotation: !Rpy { deg: [-90.0, 0.0, -90.0] }
- add_model:
    name: stand
    file: package://shunjun_drake/stand.sdf
- add_weld:
    parent: world
    child: stand::stand_body
- add_model:
    name: camera
    file: package://shunjun_drake/camera.sdf
- add_frame:
    name: camera_mount
    X_PF:
      base_frame: shunjun_arm::arm_base
      translation: [-0.087658420, -0.168287655, -0.191628695]
      rotation: !Rpy { deg: [-0.191337276, -11.031947199, 3.830351578] }
- add_weld:
    parent: camera_mount
    child: camera::camera_body
- add_model:
    name: opponent
    file: package://shunjun_drake/opponent.sdf
- add_weld:
    parent: world
    child: opponent::opponent_body
    X_PC:
      translation: [0.50, 0.0, 0.0]
      rotation: !Rpy { deg: [0.0, 0.0, 180.0] }
