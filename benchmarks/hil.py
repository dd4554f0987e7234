"""Hardware in the loop: the whole robot on the real station over the ICS emulator.

`shunjun servo emulate` runs in its own process on a pty; the station is the
real one (`diagrams/hil.yaml`: IcsServos through pyserial and the
IcsServoInterface, every byte) with a camera rendering the mirror plant (the
emulated arm's true geometry where the servos' replies put it, the ToF
camera's noise). Everything runs in real time, so this takes a few minutes.

1. **Self-calibration** from the ruler model: the marker through `--poses`
   poses, measured through the camera and the detector, the 15 parameters
   solved (``calibration_mean_mm``, target <= 2).
2. **A bout at 0 faults** of `--duration` s with that calibration: each strike
   chosen from what the camera sees, planned, played on the servos and judged
   from the mirror's geometry (``valid_hit_rate``, target >= 0.95;
   ``rule_violations`` 0; ``bus_failures`` 0); ``frame_to_command_median_ms``
   (target <= 100): wall time from the frame a strike was chosen on to its
   first servo command (app/bout_watch.py says how it is read). The bout is
   logged (MCAP) and ``shunjun log summary``'s figure from the log is reported
   beside it (``log_frame_to_command_*``: run time, and wall time from when the
   logger saw the frame), with ``replay_reproduced_rate`` of that log.
3. **A bout with `--fault-rate` faults** (1 %: every kind the emulator has,
   drawn per answered command): no command outside the joint limits, and the
   strikes lost (not a valid hit) at most 1 in 50.

The machine may be shared: the bout drops real-time lag beyond 50 ms rather
than catching up in a burst (``lag_dropped_s``, ``real_time_factor``), and
the servo interface warns when its loop cannot keep 100 Hz.

Prints a table, then ONE JSON line last.

    .venv/bin/python benchmarks/hil.py [--duration 60] [--fault-duration 60] [--poses 30]
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

from shunjun_drake.app.fight import FightOptions, fight
from shunjun_drake.app.hil import EmulatorProcess, with_port
from shunjun_drake.app.replay import replay
from shunjun_drake.runlog import open_run_log, read_log
from shunjun_drake.runlog.summary import summarize
from shunjun_drake.station import load_scenario


def _faults(summary: str) -> dict:
    """The emulator's fault counts from its last line ("... faults {'late': 3, ...}")."""
    _, _, tail = summary.partition("faults ")
    try:
        return dict(ast.literal_eval(tail)) if tail else {}
    except (ValueError, SyntaxError):
        return {}


def _bout(scenario, options: FightOptions, *, fault_rate: float, seed: int,
          log: Path | None = None) -> tuple[dict, dict]:
    with EmulatorProcess(fault_rate=fault_rate, seed=seed) as emu:
        if log is None:
            figures = fight(with_port(scenario, emu.port), options, progress=print)
        else:
            with open_run_log(log, command="benchmarks/hil.py"):
                figures = fight(with_port(scenario, emu.port), options, progress=print)
    return figures, _faults(emu.summary)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="bout at 0 faults [s]")
    ap.add_argument("--fault-duration", type=float, default=60.0,
                    help="bout with faults [s] (0: skip it)")
    ap.add_argument("--fault-rate", type=float, default=0.01)
    ap.add_argument("--poses", type=int, default=30, help="calibration poses")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    scenario = load_scenario("hil")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="shunjun_hil_") as tmp:
        clean, _ = _bout(scenario, FightOptions(duration_s=args.duration, seed=args.seed,
                                                calibrate_poses=args.poses,
                                                workdir=Path(tmp)),
                         fault_rate=0.0, seed=args.seed, log=Path(tmp) / "hil.mcap")
        logged = summarize(read_log(Path(tmp) / "hil.mcap"))["frame_to_command_ms"]
        replayed = replay(Path(tmp) / "hil.mcap").rate
        faulty, faults = {}, {}
        if args.fault_duration > 0:
            calibrated = dataclasses.replace(scenario, calibration=str(Path(tmp) /
                                                                       "calibration.yaml"))
            faulty, faults = _bout(calibrated, FightOptions(duration_s=args.fault_duration,
                                                            seed=args.seed + 1),
                                   fault_rate=args.fault_rate, seed=args.seed + 1)
    executed = [d for d in faulty.get("strike_details", []) if d["result"] != "not_planned"]
    lost = [d for d in executed if d["result"] != "valid_hit"]
    res = {
        "calibration_mean_mm": clean["calibration_mean_mm"],
        "calibration_initial_mean_mm": clean["calibration_initial_mean_mm"],
        "calibration_samples": clean["calibration_samples"],
        "calibration_holdout_rms_mm": clean["calibration_holdout_rms_mm"],
        "bout_s": clean["bout_s"],
        "strikes": clean["strikes"],
        "valid_hits": clean["valid_hits"],
        "valid_hit_rate": clean["valid_hit_rate"],
        "not_planned": clean["verdicts"].get("not_planned", 0),
        "rule_violations": clean["rule_violations"],
        "bus_failures": clean["bus_failures"],
        "bus_retries": clean["bus_retries"],
        "bus_timeouts": clean["bus_timeouts"],
        "bus_bad_replies": clean["bus_bad_replies"],
        "bus_last_error": clean["last_error"],
        "safe_stop": clean["safe_stop"],
        "out_of_limit_commands": clean["out_of_limit_commands"],
        "frame_to_command_median_ms": clean["frame_to_command_median_ms"],
        "frame_to_command_max_ms": clean["frame_to_command_max_ms"],
        "frame_to_command_sim_median_ms": clean["frame_to_command_sim_median_ms"],
        "log_frame_to_command_median_ms": logged["median"],
        "log_frame_to_command_max_ms": logged["max"],
        "log_frame_to_command_wall_median_ms": logged["wall_median"],
        "log_frame_to_command_strikes": logged["count"],
        "replay_reproduced_rate": replayed,
        "real_time_factor": clean["real_time_factor"],
        "lag_dropped_s": clean["lag_dropped_s"],
        "servo_update_ms": clean["servo_update_ms"],
        "fault_rate": args.fault_rate if faulty else 0.0,
        "faults_injected": sum(faults.values()),
        "fault_kinds": faults,
        "fault_bout_s": faulty.get("bout_s"),
        "fault_strikes": len(executed),
        "fault_strikes_lost": len(lost),
        "fault_lost_per_50": round(50 * len(lost) / len(executed), 2) if executed else None,
        "fault_valid_hit_rate": faulty.get("valid_hit_rate"),
        "fault_rule_violations": faulty.get("rule_violations"),
        "fault_out_of_limit_commands": faulty.get("out_of_limit_commands"),
        "fault_rejected_commands": faulty.get("rejected_commands"),
        "fault_bus_retries": faulty.get("bus_retries"),
        "fault_bus_failures": faulty.get("bus_failures"),
        "fault_reading_glitches": faulty.get("reading_glitches"),
        "fault_safe_stop": faulty.get("safe_stop"),
        "fault_real_time_factor": faulty.get("real_time_factor"),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    for d in lost:
        print(f"lost to faults: {d['technique']} at {d['start_s']} s: {d['result']} "
              f"({d['detail']})")
    print(f"{'measure':32s} value")
    for key, v in res.items():
        print(f"{key:32s} {v}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
