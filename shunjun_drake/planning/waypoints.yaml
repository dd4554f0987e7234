# Named postures of the strike planner, in SERVO angles [rad]
# (shoulder_pitch, upper_arm_twist, elbow_pitch, forearm_twist, wrist_pitch),
# and which wind-up each technique swings through from each side.
# Loaded with pydrake.common.yaml.yaml_load_typed into waypoints.WaypointSet.
home: chudan
postures:
  # The guard posture (station.CHUDAN_RAD, where the station starts).
  chudan: [-1.3, 0.0, 2.3, 0.0, -0.3]
  # Wind-ups, the shinai raised overhead (front) or swung out 45 / 90 deg to a side.
  windup_front: [-0.996, -0.034, 2.392, 0.003, 0.002]
  windup_right45: [-0.745, 0.776, 2.225, -0.270, -0.166]
  windup_right90: [-1.087, 0.799, 2.228, -0.912, -0.753]
  windup_left45: [-0.732, -0.798, 2.257, 0.345, -0.216]
  windup_left90: [-1.104, -0.829, 2.239, 0.904, -0.786]
techniques:
  # side -> wind-ups to try in order, the first side is the default; do and kote
  # always wind up to the side or diagonally (the seed's obstacle heuristic).
  men:
    sides: [front]
    windup: {front: [windup_front]}
  tsuki:
    sides: [front]
    retract_m: 0.07
    windup: {front: [chudan, windup_front]}
  do:
    sides: [right, left]
    backoff_rad: [1.2, 0.8]
    windup: {right: [windup_right90, windup_right45], left: [windup_left90, windup_left45]}
  kote:
    sides: [left, front, right]
    windup: {right: [windup_right45, windup_right90], front: [windup_left45, windup_right45], left: [windup_left45, windup_left90]}
# Initial guesses of the strike-posture IK after the previous solution, in order.
ik_starts: [chudan, windup_front, windup_right45, windup_left45]
# Strike postures [servo rad] at the default opponent placement, the IK's first
# start (after the previous solution); regenerate with
# `python -m shunjun_drake.planning.seeds`.
ik_seeds:
  do/right: [-1.4755, -0.7129, 1.4241, 1.3072, 1.219]
  do/left: [-1.5508, 0.5771, 1.5035, -1.3085, 1.1313]
  kote/front: [-1.2848, -1.0107, 2.4094, -0.8365, -1.3177]
  kote/left: [-1.3095, -0.9287, 2.4508, -0.6985, -1.2835]
  men/front: [-0.8102, -0.0108, 1.9128, 0.0735, -0.59]
  tsuki/front: [-1.5508, 0.4601, 2.4511, 0.9051, -0.6793]
