"""`shunjun teach`: record a motion by moving the free arm by hand, and play it back.

`teach_record` opens the scenario's ICS bus, frees the chosen servos (the
others hold), reads the arm at >= 50 Hz for the given time and saves the
motion (match/teach.py). `teach_play` plans it from where the arm is (toppra
within the limits, certified, collision-checked in the controller's model with
the scenario's opponent) and plays it on the servos in real time. Both return
their figures for one JSON line.
"""

import math

import numpy as np

from shunjun_drake.errors import ConfigError
from shunjun_drake.ics.bus import IcsBus
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.match.teach import (
    load_motion,
    plan_replay,
    play_on_bus,
    record_motion,
    replay_rms_deg,
    save_motion,
)
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.station.scenario import Scenario, controller_robot


def _bus(scenario: Scenario) -> tuple[IcsBus, IcsServos]:
    servos = scenario.servos
    if not isinstance(servos, IcsServos):
        raise ConfigError(f"teach drives the servos by hand and needs `servos: !IcsServos`; "
                          f"the scenario has {type(servos).__name__} (use `real`, or --port "
                          f"to the ICS emulator)")
    bus = IcsBus(servos.port, servos.baudrate, timeout_s=servos.timeout_s,
                 retries=servos.retries, low_latency=servos.low_latency)
    return bus, servos


def teach_record(scenario: Scenario, name: str, path, *, duration_s: float, joints,
                 rate_hz: float, force: bool = False) -> dict:
    """Record `name` by hand for `duration_s` and save it to `path`; the figures."""
    bus, servos = _bus(scenario)
    with bus:
        motion = record_motion(bus, servos, name, duration_s=duration_s, joints=joints,
                               rate_hz=rate_hz)
    save_motion(motion, path, force=force)
    span = np.degrees(np.ptp(motion.positions_rad, axis=0))
    return {"motion": name, "file": str(path), "samples": len(motion.times_s),
            "rate_hz": round(motion.rate_hz, 1), "read": motion.read, "joints": motion.joints,
            "span_deg": [round(float(x), 1) for x in span]}


def teach_play(scenario: Scenario, path) -> dict:
    """Plan the motion in `path` from where the arm is and play it; the figures."""
    motion = load_motion(path)
    robot = controller_robot(scenario)
    model = PlanningModel(robot, opponent=scenario.opponent, camera_pose=scenario.camera_pose)
    bus, servos = _bus(scenario)
    maps = servos.joint_maps()
    with bus:
        start = np.array([maps[j].to_rad(bus.capture_and_hold(sid))
                          for j, sid in enumerate(servos.ids)])
        traj = plan_replay(motion, model, np.clip(start, robot.lower, robot.upper))
        times, replayed = play_on_bus(bus, servos, traj, period_s=servos.period_s)
    return {"motion": motion.name, "duration_s": round(traj.end_time(), 3),
            "taught_s": round(float(motion.times_s[-1] - motion.times_s[0]), 3),
            "commands": len(times),
            "teach_replay_rms_deg": round(replay_rms_deg(motion.positions_rad, replayed), 3)
            if len(replayed) else math.nan}
