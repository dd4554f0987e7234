"""`shunjun run`: the robot on the real servos or the ICS emulator; one JSON line."""

import argparse
import contextlib
import dataclasses
import json
import sys

from shunjun_drake.app.fight import FightOptions, fight
from shunjun_drake.app.hil import EmulatorProcess, needs_emulator, with_port
from shunjun_drake.app.match import CALIBRATION_FILES
from shunjun_drake.app.run import MOTIONS, run
from shunjun_drake.camera.config import NoCamera
from shunjun_drake.cli.bus_scenario import scenario_with_bus
from shunjun_drake.cli.log import add_log_options, run_log
from shunjun_drake.cli.options import (
    BAUD,
    PORT,
    POSES,
    PROBABILITY,
    SCENARIO,
    SEED,
    InputFile,
    Number,
    OutputFolder,
    add_contact_speed,
    add_force,
)
from shunjun_drake.errors import ConfigError
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.ics.protocol import BAUDRATES
from shunjun_drake.scene.motion import PROFILES

#: The longest `--hold` [s]: an hour of holding the guard is a soak test, longer is a typo.
MAX_HOLD_S = 3600.0
#: The longest bout (`--duration`) [s]: a day of fighting is a soak test, longer is a typo.
MAX_BOUT_S = 86400.0
REFEREE_SCRIPT = InputFile("referee script", "a YAML file: `events: [{time_s: 1.0, command: "
                                             "hajime}, {time_s: 20.0, command: yame}]`")


def add_subparser(subparsers, name: str, help: str) -> None:
    p = subparsers.add_parser(name, help=help, description=(
        "Run the robot from a scenario: the real KONDO servos (the shipped `real`) or the "
        "ICS emulator (`shunjun servo emulate`, then --port PTY; or --emulate, which starts "
        "it in another process, as `--scenario hil` does by itself). With a camera in the "
        "scenario and no --motion the robot fights closed loop in real time (camera -> "
        "detector -> calibration -> rules -> planner -> servos) for --duration; with "
        "--motion, or without a camera, it soft-starts into chudan and plays that one "
        "motion. Ends with one JSON line. Exits 1 when the servos' fault policy latched a "
        "safe stop (the run ends there) or a servo was not answering at the end."))
    p.add_argument("--scenario", type=SCENARIO, default="real",
                   help="scenario: a YAML path or a shipped name (default: real)")
    p.add_argument("--port", type=PORT, default=None,
                   help="serial device or pyserial URL (overrides YAML)")
    p.add_argument("--baud", type=BAUD, default=None,
                   help=", ".join(map(str, BAUDRATES)) + " (overrides YAML)")
    p.add_argument("--motion", choices=MOTIONS, default=None,
                   help="play one motion open loop: home holds the guard; men, kote, do, tsuki: "
                        "that strike as the planner plans it at the scenario's opponent "
                        "placement (default: the bout with a camera, home without)")
    p.add_argument("--hold", type=Number(float, 0.0, MAX_HOLD_S), default=1.0,
                   help=f"seconds to hold for `home` (at most {MAX_HOLD_S:g})")
    p.add_argument("--duration", type=Number(float, 1.0, MAX_BOUT_S), default=60.0,
                   help="seconds of the bout (default 60)")
    p.add_argument("--self-calibrate", action="store_true",
                   help="before the bout, calibrate camera and arm from the controller's "
                        "model: the marker on the shinai tip through --poses poses, measured "
                        "through the camera (otherwise the scenario's `calibration`)")
    p.add_argument("--poses", type=POSES, default=30,
                   help="calibration poses for --self-calibrate (default 30)")
    p.add_argument("--out", default=None, type=OutputFolder(CALIBRATION_FILES),
                   help="folder to keep the --self-calibrate samples and YAML "
                        "(default: temporary)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the strategy's choices")
    p.add_argument("--choice", choices=("uniform", "most_likely"), default="uniform",
                   help="how the strategy picks among the allowed and seen techniques: at "
                        "random, or the one most likely to land (each plan's hit probability "
                        "under the calibration's and the detector's uncertainty)")
    p.add_argument("--emulate", action="store_true",
                   help="start the ICS emulator (`shunjun servo emulate`) in another process "
                        "and run on its pty (implied by a scenario with `port: emulator`)")
    p.add_argument("--fault-rate", type=PROBABILITY, default=0.0,
                   help="the started emulator's random fault probability per command")
    p.add_argument("--referee-script", type=REFEREE_SCRIPT, default=None,
                   help="the referee's timed calls (はじめ hajime, 待て mate / mate_free, 止め "
                        "yame) for the bout; with it, or the operator's keys (stdin a "
                        "terminal), or --meshcat, the robot waits for はじめ")
    p.add_argument("--meshcat", action="store_true",
                   help="show the bout in a Meshcat, with a button for each referee command")
    p.add_argument("--track", action="store_true",
                   help="track the targets across frames and aim each strike where its target "
                        "will be at the contact (a Kalman filter, the plan iterated to its own "
                        "contact time, a commit point, an abort), as the simulated bout does")
    p.add_argument("--opponent-motion", choices=PROFILES, default=None,
                   help="move the opponent along this seeded profile (scene/motion.py; "
                        "overrides the scenario's `opponent_motion`): the simulated one, "
                        "or in the loop the mirror's that the MirrorCamera renders")
    p.add_argument("--opponent-speed", type=Number(float, 0.0, 0.5), default=None,
                   help="the moving opponent's cruise speed [m/s] (default 0.1 with "
                        "--opponent-motion)")
    add_contact_speed(p)
    add_force(p, "the files an earlier run left in --out, and the run log")
    add_log_options(p)
    p.set_defaults(func=_cli)


def with_opponent_motion(scenario, args: argparse.Namespace):
    """The scenario with --opponent-motion and --opponent-speed applied (seeded by --seed)."""
    if args.opponent_motion is None:
        if args.opponent_speed is not None:
            raise ConfigError("--opponent-speed is the speed of --opponent-motion: name the "
                              f"profile too ({', '.join(PROFILES)})")
        return scenario
    speed = 0.1 if args.opponent_speed is None else args.opponent_speed
    motion = dataclasses.replace(scenario.opponent_motion, profile=args.opponent_motion,
                                 speed_m_s=speed, seed=args.seed)
    return dataclasses.replace(scenario, opponent_motion=motion)    # checked by the station


def _cli(args: argparse.Namespace) -> int:
    scenario = with_opponent_motion(scenario_with_bus(args), args)
    emulate = args.emulate or needs_emulator(scenario)
    if emulate and not isinstance(scenario.servos, IcsServos):
        raise ConfigError(f"--emulate needs a scenario with `servos: !IcsServos`; "
                          f"{args.scenario} uses {type(scenario.servos).__name__}")
    if args.fault_rate and not emulate:
        raise ConfigError("--fault-rate sets the emulator's faults: add --emulate")
    bout = args.motion is None and not isinstance(scenario.camera, NoCamera)
    if args.track and not bout:
        raise ConfigError("--track follows the targets through the camera in the closed-loop "
                          "bout: it needs a camera in the scenario and no --motion")
    if args.self_calibrate and not bout:
        raise ConfigError("--self-calibrate calibrates for the bout: it needs a camera in the "
                          "scenario and no --motion")
    options = None
    if args.contact_speed is not None:
        # Deferred: the planner takes ~1.5 s to import, and only strikes need it.
        from shunjun_drake.planning.strike import PlannerOptions
        options = PlannerOptions(contact_speed_m_s=args.contact_speed)
    with contextlib.ExitStack() as stack:
        if emulate:
            emulator = stack.enter_context(EmulatorProcess(fault_rate=args.fault_rate,
                                                           seed=args.seed))
            scenario = with_port(scenario, emulator.port, args.scenario)
        stack.enter_context(run_log(args, "run"))
        if bout:
            meshcat = None
            if args.meshcat:
                # Deferred: only a run with a Meshcat needs its server.
                from pydrake.geometry import StartMeshcat
                meshcat = StartMeshcat()
            figures = fight(scenario, FightOptions(
                duration_s=args.duration, seed=args.seed, choice=args.choice,
                calibrate_poses=args.poses if args.self_calibrate else 0, workdir=args.out,
                overwrite=args.force, contact_speed_m_s=args.contact_speed,
                referee_script=args.referee_script, keyboard=sys.stdin.isatty(),
                # The calls through the speaker on the robot; on the emulator, the track.
                play_calls=isinstance(scenario.servos, IcsServos) and not emulate,
                tracking=args.track),
                progress=print, meshcat=meshcat)
            # 止め (or 待て free) leaves the servos free on the referee's word.
            freed = figures["servo_mode"] == "free" and figures.get("referee_mode") in (
                "ended", "free")
            ok = not figures["safe_stop"] and (figures["servo_mode"] == "running" or freed)
            ended = (f"the bout ended {figures['servo_mode']} at {figures['bout_s']} s: "
                     f"{figures['last_error'] or 'a servo never answered'}")
        else:
            figures = run(scenario, motion=args.motion or "home", hold_s=args.hold,
                          planner_options=options)
            ok = figures["completed"] and figures["mode"] == "running"
            ended = (f"the run ended {figures['mode']} at {figures['ended_at_s']} s: "
                     f"{figures['last_error'] or 'a servo never answered'}")
    print(json.dumps(figures))
    # The servo interface's fault policy judges the whole run (a safe stop is
    # latched): success is a run that played to its end with every servo answering.
    if ok:
        return 0
    print(f"shunjun run: {ended}", file=sys.stderr)
    return 1
