"""Find the IK seeds stored in waypoints.yaml (`ik_seeds`): one strike posture per
technique and side at the default opponent placement, chosen over many random
starts as the one whose whole plan (wind-up, timing, path check) succeeds
fastest to the strike. `python -m shunjun_drake.planning.seeds` prints them.
"""

from __future__ import annotations

import numpy as np

from shunjun_drake import scene
from shunjun_drake.planning.ik import StrikePosture, solve_strike_posture
from shunjun_drake.planning.ik_problem import IkOptions
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import try_plan_strike
from shunjun_drake.planning.strike import StrikeRequest
from shunjun_drake.planning.waypoints import load_waypoints
from shunjun_drake.robot import RobotParams, seed_measured
from shunjun_drake.rules import TECHNIQUE_TARGET

#: Random starts beyond the named postures are one of them moved this much per joint,
#: uniformly at most [rad].
START_SPREAD_RAD = 0.6
#: A seed's score is its plan's time to the strike plus this times its planning time
#: (a tie-break) [s/ms].
PLAN_MS_WEIGHT_S = 1e-3


def find_seeds(robot: RobotParams | None = None, *, starts: int = 40, seed: int = 0) -> dict:
    robot = robot or seed_measured()
    model = PlanningModel(robot, opponent=scene.OpponentPlacement())
    wp = load_waypoints(robot=robot)
    rng = np.random.default_rng(seed)
    out = {}
    for tech in sorted(wp.techniques):
        for side in wp.sides(tech):
            C = model.target_centre_O_to_A(TECHNIQUE_TARGET[tech])
            base = [q for _, q in wp.windups(tech, side)] + [wp.posture(n) for n in wp.ik_starts]
            best = None
            for k in range(starts):
                q0 = base[k % len(base)]
                if k >= len(base):         # past the named postures: one of them moved
                    q0 = q0 + rng.uniform(-START_SPREAD_RAD, START_SPREAD_RAD, 5)
                q0 = np.clip(q0, robot.lower, robot.upper)
                res = solve_strike_posture(model, tech, C, side=side,
                                           starts=[("rand", model.to_true(q0))],
                                           options=IkOptions(max_starts=1))
                if not isinstance(res, StrikePosture):
                    continue
                plan = try_plan_strike(StrikeRequest(tech, list(C), side, 1), model=model,
                                       waypoints=wp, previous={(tech, side): res.q_servo})
                if not hasattr(plan, "strike_time_s") or not plan.figures["ik_start"].startswith("previous"):
                    continue
                score = plan.strike_time_s + PLAN_MS_WEIGHT_S * plan.figures["plan_ms"]
                if best is None or score < best[0]:
                    best = (score, res.q_servo, plan.figures["windup"])
            if best is not None:
                out[f"{tech}/{side}"] = [round(float(v), 4) for v in best[1]]
                print(f"# {tech}/{side}: strike at {best[0]:.3f} s via {best[2]}")
    return out


if __name__ == "__main__":
    seeds = find_seeds()
    print("ik_seeds:")
    for key, q in seeds.items():
        print(f"  {key}: {q}")
