# Hardware in the loop: the real station -- five KONDO ICS servos through pyserial and the
# IcsServoInterface, byte for byte -- over the ICS emulator in another process, and a
# camera that renders the mirror plant (the arm where the servos' replies put it, with
# the true robot's geometry; the opponent where this file puts it) with the simulated
# ToF camera's noise. `port: emulator` means "start `shunjun servo emulate` and use its
# pty": `shunjun run --scenario hil --self-calibrate` does (or pass --port PTY of an
# emulator you started). The controller starts from the ruler model, as on the robot.
# Load with shunjun_drake.station.load_scenario("hil").
random_seed: 0
# The emulated arm's own geometry (what the camera sees, what calibration must find).
true_robot: seed_measured
robot: nominal
calibration: ""
servos: !IcsServos
  port: emulator
  baudrate: 1250000
  ids: [0, 1, 2, 3, 4]
  # Reply margin [s]: the real adapter's 20 ms, doubled -- the emulator is a process on a
  # possibly busy CPU, and its replies wait for the scheduler (its `late` fault, 50 ms,
  # still times out).
  timeout_s: 0.04
  period_s: 0.01
  retries: 1
  eeprom_timeout_s: 1.0
  low_latency: true
  neutral_ics: [7500, 7500, 7500, 7500, 7500]
  sign: [1, 1, 1, 1, 1]
  neutral_angle_rad: [0.785398, 0.0, 0.401426, 0.0, 0.0]
  lower_limit_ics: [3500, 3500, 3500, 3500, 3500]
  upper_limit_ics: [11500, 11500, 11500, 11500, 11500]
  stretch: []
  speed: []
  max_consecutive_failures: 10
  miss_window_updates: 50
  max_miss_fraction: 0.2
  safe_stop: hold
  min_rate_fraction: 0.8
  soft_start_ramp_s: 1.0
  velocity_filter_s: 0.02
# A DS325-like ToF camera at the seed's pose (camera_pose defaults), rendering the mirror;
# the colour camera at the depth camera's size (the detector reads the registered colour)
# keeps the rendering within a real-time budget.
camera: !MirrorCamera
  rate_hz: 10.0
  color_width: 320
  color_height: 240
opponent:
  distance_m: 0.50
  lateral_m: 0.0
  yaw_deg: 0.0
calibration_marker: false
