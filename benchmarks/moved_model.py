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
from shunjun_drake.robot import RobotParams


def main(n: int = 20) -> dict:
    model = PlanningModel(RobotParams(), opponent=scene.OpponentPlacement())
    times = []
    for i in range(n):
        shift = np.array([0.01 * (i + 1), 0.01 * ((i % 5) - 2), 0.01 * ((i % 3) - 1)])
        t = time.perf_counter()
        model.moved(shift)
        times.append(time.perf_counter() - t)
    return {"bench": "moved_model", "n": n, "median_s": round(statistics.median(times), 5),
            "min_s": round(min(times), 5), "max_s": round(max(times), 5)}


if __name__ == "__main__":
    print(json.dumps(main(int(sys.argv[1]) if len(sys.argv) > 1 else 20)))
