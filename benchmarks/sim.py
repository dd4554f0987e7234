"""Real-time factor of the simulated station (no camera) playing a 2 s strike.

Builds the station from diagrams/sim.yaml, plays the demo's men strike
(chudan -> wind-up -> men -> wind-up -> chudan, cut or held to 2.0 s of
simulated time) repeatedly, and reports the median real-time factor. Prints
one JSON line last.
"""
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pydrake.systems.analysis import Simulator  # noqa: E402

from shunjun_drake.hits import classify_strike  # noqa: E402
from shunjun_drake.robot import resolve_robot  # noqa: E402
from shunjun_drake.station.playback import station_playing  # noqa: E402
from shunjun_drake.station.scenario import load_scenario  # noqa: E402
from tests.reference_strike import hand_planned_men  # noqa: E402

SIM_S = 2.0


def main(repeats: int = 21) -> dict:
    scenario = load_scenario("sim")
    robot = resolve_robot(scenario.true_robot)
    traj, _, t_strike = hand_planned_men(scenario, robot)
    diagram, station = station_playing(scenario, traj)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    walls, results = [], []
    for _ in range(repeats):
        diagram.SetDefaultContext(context)
        context.SetTime(0.0)
        simulator.Initialize()
        t0 = time.perf_counter()
        simulator.AdvanceTo(SIM_S)
        walls.append(time.perf_counter() - t0)
        contacts = station.GetOutputPort("contacts").Eval(station.GetMyContextFromRoot(context))
        results.append(classify_strike(list(contacts), "men").result)
        print(f"run {len(walls)}: {walls[-1] * 1000:.1f} ms wall for {SIM_S} s -> "
              f"RTF {SIM_S / walls[-1]:.1f} ({results[-1]})", flush=True)
    time_step = scenario.servos.time_step_s
    figures = {
        "real_time_factor": round(SIM_S / statistics.median(walls), 2),
        "real_time_factor_min": round(SIM_S / max(walls), 2),
        "real_time_factor_max": round(SIM_S / min(walls), 2),
        "sim_seconds": SIM_S,
        "wall_median_ms": round(statistics.median(walls) * 1000, 1),
        "repeats": repeats,
        "time_step_s": time_step,
        "steps": int(round(SIM_S / time_step)),
        "us_per_step": round(statistics.median(walls) / (SIM_S / time_step) * 1e6, 1),
        "strike_time_s": round(t_strike, 3),
        "all_valid_hits": all(r == "valid_hit" for r in results),
    }
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    main()
