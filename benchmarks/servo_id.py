"""Servo identification against known values: the ICS emulator's configured speed, acceleration
and delay, recovered through the hardware path (IcsServoInterface, IcsBus, a real pty).

For each trial the emulated servos get per-joint values (the first trial a fixed set, the
others drawn from a seeded generator within what hobby servos do), `shunjun servo identify`'s
moves play on all five joints and the fit's result is compared with what was configured:
the error of each value [%], the largest of them all (`limit_error_pct_max`, target <= 5),
the wall time of the moves and of the fit. The emulated servos move in simulation time (a
SteppedClock) by default, so the figures do not depend on how busy the machine is;
`--wall-clock` runs the loop in real time with the servos on the wall clock instead (the
loop's jitter then shows in the delay).

Then the same moves on the simulated servos (SimServos: the MultibodyPlant under the arm's
own load, the default scenario with `--sim-delay` of response delay) report what they do:
the values a nominal robot's limits can be set from.

Prints a table, then ONE JSON line last.

    .venv/bin/python benchmarks/servo_id.py [--trials 3] [--wall-clock] [--sim-delay 0.01]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

from shunjun_drake.app.identify import run_identification
from shunjun_drake.ics.emulator import IcsEmulator, SteppedClock, default_servos
from shunjun_drake.robot import JOINT_NAMES
from shunjun_drake.servo_model import ServoDynamics
from shunjun_drake.station.scenario import Scenario, SimServos, load_scenario

FIXED = ServoDynamics(speed_rad_s=[4.0, 5.0, 5.5, 6.0, 6.5],
                      acceleration_rad_s2=[60.0, 90.0, 70.0, 150.0, 200.0],
                      delay_s=[0.012, 0.015, 0.02, 0.008, 0.01])


def _draw(rng) -> ServoDynamics:
    """Speeds, accelerations and delays a loaded hobby servo may have, such that the default
    0.5 rad step reaches full speed (v^2 / a <= 0.4 rad; identify refuses a shorter one)."""
    v = rng.uniform(3.5, 7.0, 5)
    a = rng.uniform(np.maximum(50.0, v * v / 0.4), 250.0)
    return ServoDynamics(speed_rad_s=v.round(3).tolist(), acceleration_rad_s2=a.round(1).tolist(),
                         delay_s=rng.uniform(0.004, 0.03, 5).round(4).tolist())


def _trial(dyn: ServoDynamics, wall_clock: bool) -> tuple[list[dict], float, float]:
    clock = None if wall_clock else SteppedClock()
    with IcsEmulator(default_servos(dynamics=dyn), **({} if clock is None else {"clock": clock})
                     ) as emu:
        s = load_scenario("real")
        s = dataclasses.replace(s, servos=dataclasses.replace(s.servos, port=emu.port,
                                                              timeout_s=0.1))
        r = run_identification(s, clock=clock, realtime=True)
    rows = []
    for f in r.fits:
        j = JOINT_NAMES.index(f.joint)
        want = (dyn.speed_rad_s[j], dyn.acceleration_rad_s2[j], dyn.delay_s[j])
        got = (f.speed_rad_s, f.acceleration_rad_s2, f.delay_s)
        rows.append(dict(joint=f.joint, want=want, got=got,
                         err_pct=[100.0 * abs(g / w - 1.0) for g, w in zip(got, want)],
                         rms_deg=float(np.degrees(f.rms_residual_rad))))
    return rows, r.run_s, r.fit_s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=3, help="emulator trials (first: fixed set)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--wall-clock", action="store_true",
                    help="the emulated servos on the wall clock, the loop in real time")
    ap.add_argument("--sim-delay", type=float, default=0.0,
                    help="SimServos response delay for the simulated run [s]")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    errors, run_s, fit_s = [], [], []
    print(f"{'trial':>5s} {'joint':16s} {'speed want/got':>15s} {'accel want/got':>15s} "
          f"{'delay ms want/got':>18s} {'max err %':>9s}")
    for k in range(args.trials):
        dyn = FIXED if k == 0 else _draw(rng)
        rows, rs, fs = _trial(dyn, args.wall_clock)
        run_s.append(rs)
        fit_s.append(fs)
        for r in rows:
            (vw, aw, dw), (vg, ag, dg) = r["want"], r["got"]
            errors.append(r["err_pct"])
            print(f"{k:5d} {r['joint']:16s} {vw:7.2f}/{vg:<7.2f} {aw:7.1f}/{ag:<7.1f} "
                  f"{dw * 1e3:8.1f}/{dg * 1e3:<8.1f} {max(r['err_pct']):9.2f}")
    err = np.array(errors)                 # (trials * 5, 3): speed, acceleration, delay
    t0 = time.perf_counter()
    sim = run_identification(Scenario(servos=SimServos(servo_delay_s=[args.sim_delay] * 5)))
    sim_wall = time.perf_counter() - t0
    print("simulated servos (SimServos, under the arm's own load):")
    for f in sim.fits:
        print(f"      {f.joint:16s} {f.speed_rad_s:7.2f} rad/s {f.acceleration_rad_s2:7.1f} "
              f"rad/s^2 {f.delay_s * 1e3:6.1f} ms  rms {np.degrees(f.rms_residual_rad):.3f} deg")
    res = {
        "limit_error_pct_max": round(float(err.max()), 3),
        "speed_error_pct_max": round(float(err[:, 0].max()), 3),
        "acceleration_error_pct_max": round(float(err[:, 1].max()), 3),
        "delay_error_pct_max": round(float(err[:, 2].max()), 3),
        "limit_error_pct_median": round(float(np.median(err)), 3),
        "trials": args.trials,
        "clock": "wall" if args.wall_clock else "stepped",
        "run_s_median": round(float(np.median(run_s)), 2),
        "fit_s_median": round(float(np.median(fit_s)), 2),
        "sim_speed_rad_s": [round(f.speed_rad_s, 3) for f in sim.fits],
        "sim_acceleration_rad_s2": [round(f.acceleration_rad_s2, 1) for f in sim.fits],
        "sim_delay_s": [round(f.delay_s, 4) for f in sim.fits],
        "sim_configured_delay_s": args.sim_delay,
        "sim_wall_s": round(sim_wall, 2),
    }
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
