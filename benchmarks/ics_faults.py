"""Safe-stop time of the ICS servo path when the port dies, and the policy under 50 % faults.

Port death: runs `shunjun servo emulate` in its own process, drives the five
servos with an IcsServoInterface in real time (100 Hz), kills the emulator
(SIGKILL and SIGTERM in turn, at a random moment) and reads from the latched
status:

* the safe-stop time: wall clock from the newest good reply of any servo to
  the latched stop (``ServoStatus.safe_stop_latency_s``) [ms], which must be
  at most 100 ms;
* the time from the kill to the latch as the monitor saw it [ms].

Sustained faults: an in-process emulator drops a byte of 50 % of the replies;
the default fault policy (max_miss_fraction 0.2 of 50 updates) must latch the
stop: updates and wall time until it does. A silent bus (the adapter echoes,
no servo answers) is the consecutive-failures rule's case: every transaction
waits its reply margin, so its stop takes max_consecutive_failures updates of
5 x (1 + retries) margins.

Prints a table, then ONE JSON line last.

    .venv/bin/python benchmarks/ics_faults.py [--trials 10]
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource

from shunjun_drake.ics.config import IcsServos
from shunjun_drake.ics.emulator import IcsEmulator
from shunjun_drake.ics.interface import IcsServoInterface
from shunjun_drake.robot import CHUDAN_RAD, nominal


def _drive(port: str, policy: str, realtime: bool, t_max: float, on_start=None) -> dict:
    """Run an IcsServoInterface on port until a safe stop (or t_max); its figures."""
    cfg = IcsServos(port=port, safe_stop=policy, soft_start_ramp_s=0.0)
    b = DiagramBuilder()
    src = b.AddSystem(ConstantVectorSource(np.array(CHUDAN_RAD)))
    ics = b.AddSystem(IcsServoInterface(cfg, nominal()))
    b.Connect(src.get_output_port(), ics.get_input_port(0))
    sim = Simulator(b.Build())
    if realtime:
        sim.set_target_realtime_rate(1.0)
    ctx = ics.GetMyContextFromRoot(sim.get_mutable_context())
    seen = {}

    def monitor(_):
        st = ics.GetOutputPort("status").Eval(ctx)
        if st.safe_stop:
            seen["stop_wall_s"] = time.perf_counter()
            return EventStatus.ReachedTermination(None, st.last_error)
        return EventStatus.DidNothing()

    sim.set_monitor(monitor)
    t0 = time.perf_counter()
    try:
        sim.Initialize()
        if on_start:
            on_start()
        sim.AdvanceTo(t_max)
    finally:
        st = ics.GetOutputPort("status").Eval(ctx)
        ics.close()
    return dict(status=st, wall_s=time.perf_counter() - t0, **seen)


def _kill_trial(k: int, rng: np.random.Generator) -> dict:
    proc = subprocess.Popen([sys.executable, "-m", "shunjun_drake.cli", "servo", "emulate",
                             "--duration", "60"], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    sig = (signal.SIGKILL, signal.SIGTERM)[k % 2]
    killed = {}

    def kill_later():
        time.sleep(float(rng.uniform(0.3, 0.8)))
        killed["wall_s"] = time.perf_counter()
        proc.send_signal(sig)

    try:
        port = proc.stdout.readline().strip()
        timer = threading.Thread(target=kill_later, daemon=True)
        r = _drive(port, ("hold", "free")[(k // 2) % 2], True, 5.0, on_start=timer.start)
        timer.join()
    finally:
        proc.kill()
        proc.wait(5)
    st = r["status"]
    if not st.safe_stop:
        raise RuntimeError(f"trial {k}: no safe stop after the kill: {st.mode} {st.last_error}")
    return dict(signal=sig.name, policy=st.mode, latency_ms=st.safe_stop_latency_s * 1e3,
                kill_to_stop_ms=(r["stop_wall_s"] - killed["wall_s"]) * 1e3,
                port_errors=sum(h.port_errors for h in st.health))


def _faults_trial(seed: int) -> dict:
    with IcsEmulator(fault_rate=0.5, fault_kinds=("drop_byte",), seed=seed) as e:
        r = _drive(e.port, "hold", False, 10.0)
    st = r["status"]
    return dict(stopped=st.safe_stop, updates=st.updates, wall_s=r["wall_s"],
                update_ms=st.update_duration_s * 1e3)


def _silent_trial() -> dict:
    with IcsEmulator() as e:
        def silence():
            e.servos.clear()  # the servos lose power; the adapter still echoes
        r = _drive(e.port, "hold", True, 10.0, on_start=silence)
    st = r["status"]
    return dict(stopped=st.safe_stop, updates=st.updates, wall_s=r["wall_s"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=10, help="emulator kills")
    ap.add_argument("--fault-trials", type=int, default=3, help="runs at 50 %% dropped bytes")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    kills = [_kill_trial(k, rng) for k in range(args.trials)]
    faults = [_faults_trial(s) for s in range(args.fault_trials)]
    silent = _silent_trial()
    lat = np.array([k["latency_ms"] for k in kills])
    k2s = np.array([k["kill_to_stop_ms"] for k in kills])
    res = {
        "safe_stop_latency_median_ms": round(float(np.median(lat)), 2),
        "safe_stop_latency_max_ms": round(float(lat.max()), 2),
        "kill_to_stop_median_ms": round(float(np.median(k2s)), 2),
        "kill_to_stop_max_ms": round(float(k2s.max()), 2),
        "safe_stop_latency_within_100_ms": bool(lat.max() <= 100.0),
        "n_kills": len(kills),
        "faults50_all_stopped": all(f["stopped"] for f in faults),
        "faults50_updates_to_stop_max": max(f["updates"] for f in faults),
        "faults50_wall_to_stop_max_s": round(max(f["wall_s"] for f in faults), 2),
        "faults50_update_ms_median": round(float(np.median([f["update_ms"] for f in faults])),
                                           1),
        "n_fault_runs": len(faults),
        "silent_bus_stopped": silent["stopped"],
        "silent_bus_updates_to_stop": silent["updates"],
        "silent_bus_wall_to_stop_s": round(silent["wall_s"], 2),
    }
    print(f"{'trial':6s} {'signal':8s} {'mode':16s} {'latency_ms':>10s} {'kill_to_stop_ms':>15s}")
    for i, k in enumerate(kills):
        print(f"{i:<6d} {k['signal']:8s} {k['policy']:16s} {k['latency_ms']:10.2f} "
              f"{k['kill_to_stop_ms']:15.2f}")
    print(f"{'measure':34s} value")
    for key, v in res.items():
        print(f"{key:34s} {v}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
