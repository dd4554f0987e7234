# Replay recorded camera frames through the same diagram: the simulated robot
# and servos, with the camera's frames read from a recording folder instead of
# rendered. Make one first (a relative folder resolves against the working
# directory, so run both commands from the same one):
#   shunjun perceive record --scenario sim -o recordings/sim -n 30
# then: shunjun perceive snapshot --scenario replay -o replay.png
random_seed: 0
true_robot: seed_measured
robot: nominal
calibration: ""
servos: !SimServos
  time_step_s: 0.002
camera: !ReplayCamera
  folder: recordings/sim
  loop: true
opponent:
  distance_m: 0.50
  lateral_m: 0.0
  yaw_deg: 0.0
calibration_marker: false
