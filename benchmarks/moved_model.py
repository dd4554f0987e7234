"""How long PlanningModel.moved costs for a new shift (the tracking planner's step pays it
each time the predicted opponent enters a new grid cell): the median of N new shifts, and
the first plan against a moved model (its IK programs are built at their first use).

    python benchmarks/moved_model.py [N]   -> one JSON line
"""

import json
import statistics
import sys
import time

import numpy as np

from shunjun_drake import scene
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import try_plan_strike
from shunjun_drake.planning.strike import StrikeRequest
from shunjun_drake.robot import RobotParams


def main(n: int = 20, plans: int = 5) -> dict:
    model = PlanningModel(RobotParams(), opponent=scene.OpponentPlacement())
    times = []
    for i in range(n):
        shift = np.array([0.01 * (i + 1), 0.01 * ((i % 5) - 2), 0.01 * ((i % 3) - 1)])
        t = time.perf_counter()
        model.moved(shift)
        times.append(time.perf_counter() - t)
    # The first plan against a new moved model (its IK programs and contexts are built
    # then) against a second plan on it (warm): what entering a new cell adds on top.
    request = StrikeRequest("men", [float(v) for v in model.target_centre_O_to_A("men")])
    try_plan_strike(request, model=model)
    base = []
    for _ in range(plans):
        t = time.perf_counter()
        try_plan_strike(request, model=model)
        base.append(time.perf_counter() - t)
    first, warm = [], []
    for i in range(plans):
        moved = model.moved([0.0, 0.01 * (i - plans // 2), 0.01])
        t = time.perf_counter()
        try_plan_strike(request, model=moved)
        first.append(time.perf_counter() - t)
        t = time.perf_counter()
        try_plan_strike(request, model=moved)
        warm.append(time.perf_counter() - t)
    return {"bench": "moved_model", "n": n, "median_s": round(statistics.median(times), 5),
            "min_s": round(min(times), 5), "max_s": round(max(times), 5),
            "plans": plans, "first_plan_median_s": round(statistics.median(first), 4),
            "warm_plan_median_s": round(statistics.median(warm), 4),
            "base_plan_median_s": round(statistics.median(base), 4)}


if __name__ == "__main__":
    print(json.dumps(main(int(sys.argv[1]) if len(sys.argv) > 1 else 20)))
