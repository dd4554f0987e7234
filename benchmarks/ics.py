"""ICS bus latency against the pty emulator, compared with bare pyserial.

Runs `shunjun servo emulate` in its own process (so the emulator and the
client do not share a GIL), then measures in the same run:

* one position transaction through IcsBus.set_position (3 bytes written,
  6 read: echo + reply, full checks): median and p99 [us];
* a bare pyserial write + read of the same 3/6 bytes on the same pty;
* the five-servo update rate (five position transactions per update) [Hz];
* how far past its deadline (wire time + margin) a transaction to an absent
  servo returns: median and p99 [us];
* `shunjun run --motion men` in real time against the emulator, whose servos
  move by the wall clock: tracking error and the run's wall time (the tests
  let the servos move in simulation time instead, so they do not depend on
  how busy the machine is);
* the wire-time limit at each ICS baud rate (11 bits per byte).

Prints a table, then ONE JSON line last.

    .venv/bin/python benchmarks/ics.py [--n 20000]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time

import numpy as np
import serial

from shunjun_drake.app.run import run
from shunjun_drake.errors import ServoTimeoutError
from shunjun_drake.ics import protocol as P
from shunjun_drake.ics.bus import IcsBus
from shunjun_drake.station.scenario import load_scenario


def _bare(port: str, n: int) -> np.ndarray:
    tx = P.encode_position(1, 7500)
    out = np.empty(n)
    # 115200, not 1250000: a Linux pty refuses pyserial's 8E1 settings at the
    # speed it is already at, and from one non-standard speed to another (the
    # bus left it at 1250000); the rate means nothing on a pty
    with serial.Serial(port, 115200, parity=serial.PARITY_EVEN, timeout=0.05) as ser:
        for k in range(n):
            t0 = time.perf_counter()
            ser.reset_input_buffer()
            ser.write(tx)
            rx = ser.read(6)
            out[k] = time.perf_counter() - t0
            if len(rx) != 6:
                raise RuntimeError(f"bare pyserial: short read {rx!r}")
    return out


def _bus(port: str, n: int, n_updates: int) -> tuple[np.ndarray, float]:
    out = np.empty(n)
    perf = time.perf_counter
    with IcsBus(port, 1250000, timeout_s=0.005, retries=1) as bus:
        setp = bus.set_position
        for k in range(n):
            t0 = perf()
            setp(1, 7500)
            out[k] = perf() - t0
        t0 = perf()
        for _ in range(n_updates):
            for sid in (0, 1, 2, 3, 4):
                setp(sid, 7500)
        rate = n_updates / (perf() - t0)
        fails = sum(bus.health(i).failures for i in range(5))
        if fails:
            print(f"warning: {fails} failed transactions", file=sys.stderr)
    return out, rate


def _overshoot(port: str, n: int, margin_s: float = 0.005) -> np.ndarray:
    """Seconds past wire time + margin at which a position command to absent ID 9 returns."""
    out = np.empty(n)
    with IcsBus(port, 1250000, timeout_s=margin_s, retries=0) as bus:
        limit = P.wire_time_s(6, 1250000) + margin_s
        for k in range(n):
            t0 = time.perf_counter()
            try:
                bus.set_position(9, 7500)
            except ServoTimeoutError:
                pass
            out[k] = time.perf_counter() - t0 - limit
    return out


def _realtime_run(port: str, motion: str) -> dict:
    """`shunjun run` figures for `motion` in real time on the emulator at `port`."""
    scenario = load_scenario("real")
    scenario = dataclasses.replace(scenario, servos=dataclasses.replace(scenario.servos,
                                                                         port=port))
    f = run(scenario, motion=motion)
    return {"run_motion": motion, "run_mode": f["mode"], "run_duration_s": f["duration_s"],
            "run_wall_s": f["wall_s"],
            "run_max_error_within_delay_deg": f["max_error_within_delay_deg"],
            "run_max_tracking_error_deg": f["max_tracking_error_deg"],
            "run_median_tracking_error_deg": f["median_tracking_error_deg"],
            "run_retries": sum(f["retries"]), "run_failures": sum(f["failures"])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20000, help="transactions per measurement")
    ap.add_argument("--updates", type=int, default=4000, help="five-servo updates")
    ap.add_argument("--absent", type=int, default=200, help="transactions to an absent servo")
    ap.add_argument("--motion", default="men", help="motion of the real-time run")
    args = ap.parse_args(argv)

    proc = subprocess.Popen([sys.executable, "-m", "shunjun_drake.cli", "servo", "emulate",
                             "--duration", "600"], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        port = proc.stdout.readline().strip()
        # warm up, then interleave the two measurements so both see the same load
        _bus(port, 500, 10)
        bare, ours = [], []
        rate = 0.0
        for _ in range(2):
            bare.append(_bare(port, args.n // 2))
            o, r = _bus(port, args.n // 2, args.updates // 2)
            ours.append(o)
            rate = max(rate, r)
        bare, ours = np.concatenate(bare), np.concatenate(ours)
        over = _overshoot(port, args.absent)
        realtime = _realtime_run(port, args.motion)
    finally:
        proc.terminate()
        proc.wait(5)

    us = 1e6
    res = {
        "transaction_median_us": round(float(np.median(ours)) * us, 1),
        "transaction_p99_us": round(float(np.percentile(ours, 99)) * us, 1),
        "bare_pyserial_median_us": round(float(np.median(bare)) * us, 1),
        "bare_pyserial_p99_us": round(float(np.percentile(bare, 99)) * us, 1),
        "ratio_transaction_to_bare": round(float(np.median(ours) / np.median(bare)), 3),
        "update_rate_hz": round(rate, 1),
        "n_transactions": int(ours.size),
        "absent_overshoot_median_us": round(float(np.median(over)) * us, 1),
        "absent_overshoot_p99_us": round(float(np.percentile(over, 99)) * us, 1),
        **realtime,
    }
    for b in P.BAUDRATES:
        t = P.wire_time_s(6, b)
        res[f"wire_time_position_us_{b}"] = round(t * us, 1)
        res[f"wire_limit_update_rate_hz_{b}"] = round(1.0 / (5 * t), 1)
    print(f"{'measure':34s} value")
    for k, v in res.items():
        print(f"{k:34s} {v}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
