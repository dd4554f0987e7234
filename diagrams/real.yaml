# The real Shunjun: five KONDO ICS servos on the Dual USB adapter (HS).
# The shipped scenario `real`, the default of `shunjun run` (or --port / --baud);
# the same servos run against the emulator: start `shunjun servo emulate` and
# pass the pty it prints with --port (with a RealSense connected, or the camera's
# `playback` set to a recording). Load with shunjun_drake.station.load_scenario("real").
random_seed: 0
robot: nominal
calibration: ""
servos: !IcsServos
  # A device path or any pyserial URL (`shunjun servo ports` lists adapters, 165C:0008).
  port: /dev/ttyUSB0
  # 115200, 625000 or 1250000 as set in the servos' EEPROM (`shunjun servo probe`).
  baudrate: 1250000
  # Servo IDs of shoulder_pitch, upper_arm_twist, elbow_pitch, forearm_twist, wrist_pitch.
  ids: [0, 1, 2, 3, 4]
  # Reply margin beyond the wire time [s]; USB latency dominates (ics-protocol.md 1.1).
  timeout_s: 0.02
  period_s: 0.01
  retries: 1
  eeprom_timeout_s: 1.0
  low_latency: true
  # Joint angle <-> counts: counts = neutral_ics + sign * (angle - neutral_angle_rad) * 1697.65.
  # Calibrate sign and neutral per joint on the robot.
  neutral_ics: [7500, 7500, 7500, 7500, 7500]
  sign: [1, 1, 1, 1, 1]
  neutral_angle_rad: [0.785398, 0.0, 0.401426, 0.0, 0.0]
  # The servos' EEPROM pulse limits [counts].
  lower_limit_ics: [3500, 3500, 3500, 3500, 3500]
  upper_limit_ics: [11500, 11500, 11500, 11500, 11500]
  # Written to RAM at start; [] leaves the servos' own values.
  stretch: []
  speed: []
  # Fault policy: retry, hold the last good command; a safe stop ("hold" or "free")
  # latches when the port fails, after this many consecutive failed updates of one servo,
  max_consecutive_failures: 10
  # or when more than max_miss_fraction of the last miss_window_updates updates
  # [count] of one servo failed (a sustained miss rate).
  miss_window_updates: 50
  max_miss_fraction: 0.2
  safe_stop: hold
  # Warn when the updates take so long that the loop runs below this fraction of 1/period_s.
  min_rate_fraction: 0.8
  soft_start_ramp_s: 1.0
  velocity_filter_s: 0.02
# An Intel RealSense (the `realsense` extra): serial "" is the first one connected
# (`rs-enumerate-devices` lists them). D4xx modes: depth and colour 424x240 at 30 Hz.
# `playback: FILE.db3` plays a recording through the same code instead (make one with
# `shunjun perceive record-realsense`); `camera: !NoCamera {}` runs without a camera.
camera: !RealSenseCamera
  serial: ""
  width: 424
  height: 240
  fps: 30
  playback: ""
opponent:
  distance_m: 0.50
  lateral_m: 0.0
  yaw_deg: 0.0
calibration_marker: false
