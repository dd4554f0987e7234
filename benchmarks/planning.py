"""Strike-planner benchmark: latency, IK success, time to contact against two peers.

Over a grid of opponent placements, for each technique: plan latency (IK +
timing + checks), IK success rate, time from start to contact against (a) the
rest-to-rest per-joint bang-bang bound for the same postures and (b) the
servo-native script (each posture sent as a step, each servo running at its
own speed limit, waiting for arrival), and Drake's Toppra on the same path.
Prints one JSON line last.
"""

import json
import statistics
import sys
import time

import numpy as np

from shunjun_drake import scene
from shunjun_drake.errors import UnreachableTargetError
from shunjun_drake.hits import TECHNIQUE_TARGET
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import StrikeRequest, try_plan_strike, Unreachable
from shunjun_drake.planning.timing import DrakeToppraParametrizer, make_path
from shunjun_drake.robot import seed_measured


def servo_steps_time(postures, v, arrive_rad=0.005):
    """Each posture a step target; each servo at its own speed; next step on arrival [s]."""
    return float(sum((np.maximum(np.abs(q1 - q0) - arrive_rad, 0) / v).max()
                     for q0, q1 in zip(postures[:-1], postures[1:])))


def main(quick: bool = "--quick" in sys.argv) -> dict:
    robot = seed_measured()
    grid = [scene.OpponentPlacement(distance_m=d, lateral_m=y)
            for d in (0.48, 0.50, 0.52) for y in ((-0.02, 0.0, 0.02) if not quick else (0.0,))]
    latency, ok, n, r_bb, r_servo, r_drake = [], 0, 0, [], [], []
    for placement in grid:
        model = PlanningModel(robot, opponent=placement)
        drake = DrakeToppraParametrizer(model.plant)
        for tech in ("men", "kote", "tsuki", "do"):
            C = model.target_centre_O_to_A(TECHNIQUE_TARGET[tech])
            n += 1
            t0 = time.perf_counter()
            try:
                out = try_plan_strike(StrikeRequest(tech, list(C), "", n), model=model)
            except UnreachableTargetError:
                out = None
            dt = time.perf_counter() - t0
            if out is None or isinstance(out, Unreachable):
                print(f"{tech} at {placement}: unreachable", file=sys.stderr)
                continue
            ok += 1
            latency.append(dt * 1e3)
            P = out.postures_servo
            r_bb.append(out.strike_time_s / out.figures["bangbang_s"])
            r_servo.append(out.strike_time_s / servo_steps_time(P, robot.velocity_limit))
            path = make_path(P, robot.velocity_limit, robot.acceleration_limit)
            own = out.figures["toppra_raw_s"] if "toppra_raw_s" in out.figures else None
            from shunjun_drake.planning.timing import ToppraParametrizer
            a = ToppraParametrizer().parametrize(path, robot.velocity_limit, robot.acceleration_limit)
            b = drake.parametrize(path, robot.velocity_limit, robot.acceleration_limit)
            r_drake.append(b.end_time() / a.end_time())
            del own
            print(f"{tech:5s} d={placement.distance_m:.2f} y={placement.lateral_m:+.2f} "
                  f"plan {dt * 1e3:6.1f} ms contact {out.contact_time_s:.3f} s "
                  f"bb x{r_bb[-1]:.3f} servo-steps x{r_servo[-1]:.3f}", file=sys.stderr)
    result = dict(
        plan_median_ms=statistics.median(latency[1:] or latency),
        ik_success_rate=ok / n,
        contact_vs_bangbang_ratio=statistics.median(r_bb),
        contact_vs_bangbang_ratio_max=max(r_bb),
        contact_vs_servo_steps_ratio=statistics.median(r_servo),
        drake_toppra_duration_ratio=statistics.median(r_drake),
        cases=n)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
