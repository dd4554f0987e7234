# The simulated Shunjun with its simulated ToF camera (DS325-like, seed pose,
# per-axis scale error): for calibration in the loop and perception.
random_seed: 0
true_robot: seed_measured
robot: nominal
calibration: ""
servos: !SimServos
  time_step_s: 0.004
camera: !SimCamera
  rate_hz: 30.0
opponent:
  distance_m: 0.50
  lateral_m: 0.0
  yaw_deg: 0.0
calibration_marker: false
