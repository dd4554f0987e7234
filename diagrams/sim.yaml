# The simulated Shunjun: the seed's measured robot as the true robot, the
# controller starting from the ruler model, the seed's camera pose, the
# opponent 50 cm away. The shipped scenario `sim`: load with
# shunjun_drake.station.load_scenario("sim").
random_seed: 0
true_robot: seed_measured
robot: nominal
calibration: ""
servos: !SimServos
  time_step_s: 0.004
camera: !NoCamera {}
opponent:
  distance_m: 0.50
  lateral_m: 0.0
  yaw_deg: 0.0
calibration_marker: false
