"""Step responses of the simulated servos against the planner's limits.

Each joint of the SimServos station is commanded 0.8 rad steps each way from two
postures clear of contact (station/steps.py); the figures are the peak speed and
the smallest slope of the speed between 20 and 80 % of its peak (accelerating or
braking, with or against gravity), beside the nominal robot's planning limits
(robot.py's `acceleration_limit_rad_s2` was set from these). Prints one JSON line last.
"""

import json
import sys

from shunjun_drake.robot import JOINT_NAMES, nominal
from shunjun_drake.station.scenario import Scenario
from shunjun_drake.station.steps import measure_joint

#: The step each way [rad] and the postures it starts from [servo rad].
STEP_RAD = 0.8
STARTS = ([0.3, 0.0, 0.8, 0.0, 0.3], [0.8, 0.0, 1.2, 0.0, 0.3])


def main() -> dict:
    scenario = Scenario(true_robot="seed_measured", robot="seed_measured")
    robot = nominal()
    result = {}
    for j, name in enumerate(JOINT_NAMES):
        runs = [measure_joint(scenario, j, STEP_RAD, start) for start in STARTS]
        acc = min(r["acceleration_rad_s2"] for r in runs)
        speed = min(r["peak_speed_rad_s"] for r in runs)
        result[name] = dict(acceleration_rad_s2=round(acc, 1), peak_speed_rad_s=round(speed, 2),
                            planning_acceleration_rad_s2=float(robot.acceleration_limit[j]),
                            planning_velocity_rad_s=float(robot.velocity_limit[j]),
                            servo_setpoint_acceleration_rad_s2=float(
                                scenario.servos.servo_acceleration_rad_s2[j]))
        print(f"{name:16s} measured {acc:6.1f} rad/s^2, {speed:5.2f} rad/s; planner "
              f"{robot.acceleration_limit[j]:6.1f} rad/s^2, {robot.velocity_limit[j]:5.2f} rad/s",
              file=sys.stderr)
    result["planning_vs_measured_acceleration_max"] = max(
        r["planning_acceleration_rad_s2"] / r["acceleration_rad_s2"]
        for r in result.values() if isinstance(r, dict))
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
