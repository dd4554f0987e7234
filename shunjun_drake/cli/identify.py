"""`shunjun servo identify`: measure the servos' speed, acceleration and delay; write the robot YAML."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

from shunjun_drake.app.identify import run_identification, write_identified_robot
from shunjun_drake.cli.bus_scenario import scenario_with_bus
from shunjun_drake.cli.options import BAUD, PORT, SCENARIO, CommaList, Number, OutputFile, add_force
from shunjun_drake.errors import ConfigError
from shunjun_drake.robot import JOINT_NAMES, NAMED_ROBOTS, resolve_robot
from shunjun_drake.servo_id import MIN_AMPLITUDE_RAD, plan_experiment
from shunjun_drake.station.scenario import controller_robot

#: The largest amplitude [rad]: "small moves about chudan"; more is a swing, not a probe.
MAX_AMPLITUDE_RAD = 1.0


def add_subparser_identify(sub, name: str = "identify") -> argparse.ArgumentParser:
    p = sub.add_parser(name, help="measure each servo's speed, acceleration and delay; write "
                                  "them into the robot YAML", description=(
        "Drive each joint in turn (the others held at chudan) through small steps and ramps "
        "within its limits, read the positions back, fit the servo's speed limit, "
        "acceleration and response delay under the arm's own load, and write them into the "
        "robot YAML (the planner's limits) with their provenance. Runs on the scenario's "
        "servos: the real ones, the ICS emulator (--port PTY) or the simulated ones "
        "(a `!SimServos` scenario)."))
    p.add_argument("--scenario", type=SCENARIO, default="real",
                   help="scenario: a YAML path or a shipped name (default: real)")
    p.add_argument("--port", type=PORT, default=None,
                   help="serial device or pyserial URL (overrides YAML)")
    p.add_argument("--baud", type=BAUD, default=None, help="baud rate (overrides YAML)")
    p.add_argument("--joints", type=CommaList(JOINT_NAMES, what="joint"), default=None,
                   help="joints to identify, comma-separated (default: all)")
    p.add_argument("--amplitude", type=Number(float, MIN_AMPLITUDE_RAD, MAX_AMPLITUDE_RAD,
                                              why="small moves about chudan"),
                   default=0.5, help="move amplitude [rad] (default 0.5)")
    p.add_argument("--output", type=OutputFile(), default=None,
                   help="robot YAML to write (default: the scenario's robot file)")
    add_force(p, "the robot YAML")
    p.set_defaults(func=_cli)
    return p


def output_path(scenario, output: str | None, force: bool) -> Path:
    """Where the identified robot goes: `output`, else the scenario's robot file; refused
    (ConfigError) when that is a shipped robot or an existing file without --force."""
    if output is None:
        if scenario.robot in NAMED_ROBOTS:
            raise ConfigError(f"the scenario's robot is the shipped `{scenario.robot}`, which "
                              f"cannot be written; pass --output FILE.yaml for the identified "
                              f"robot (and name it as the scenario's `robot`)")
        output = scenario.robot
    path = Path(output)
    if path.exists() and not force:
        raise ConfigError(f"{path} exists; pass --force to replace it with the identified "
                          f"robot, or choose another --output")
    return path


def _cli(args: argparse.Namespace) -> int:
    scenario = scenario_with_bus(args)
    path = output_path(scenario, args.output, args.force)
    # The moves are checked against the limits before anything moves.
    plan_experiment(controller_robot(scenario), scenario.initial_position_rad,
                    joints=args.joints, amplitude_rad=args.amplitude)
    result = run_identification(scenario, joints=args.joints, amplitude_rad=args.amplitude,
                                scenario_name=str(args.scenario))
    robot = write_identified_robot(resolve_robot(scenario.robot), result, path)
    print(f"{'joint':16s} {'servo':>5s} {'speed rad/s':>11s} {'accel rad/s2':>12s} "
          f"{'delay ms':>8s} {'rms deg':>7s}")
    for f in result.fits:
        print(f"{f.joint:16s} {f.servo_id:5d} {f.speed_rad_s:11.3f} {f.acceleration_rad_s2:12.1f} "
              f"{f.delay_s * 1e3:8.1f} {math.degrees(f.rms_residual_rad):7.3f}")
    print(f"wrote {path} (robot `{robot.name}`)")
    print(json.dumps({"output": str(path), "backend": result.provenance.backend,
                      "joints": [dataclasses.asdict(f) for f in result.fits],
                      "run_s": round(result.run_s, 2), "fit_s": round(result.fit_s, 2)}))
    return 0
