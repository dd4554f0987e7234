"""A legal match, scripted: on hardware in the loop, then in simulation, then teach and replay.

``--station hil`` (the default): `shunjun run`'s closed-loop bout (app/fight.py)
on the real station over the ICS emulator in another process, in real time,
with the referee script はじめ, fight, 待て, はじめ, fight, 待て (free), はじめ,
fight, 止め at the rules' 3 minutes of match time (the clock runs only while
fighting: a 186 s bout by default, ``--seconds``; ``--quick``: 20 s). The
halt and free figures are read from the emulator's byte log (every command the
servos got, on the monotonic clock the referee stamps its commands with):
``halt_latency_ms_max``: 待て -> every servo's command no longer changing (one
brake command, match/brake.py);
``commands_after_halt``: commands after it, before はじめ, that differ from the
hold command; ``free_latency_ms_max``: 待て free -> the last servo's free
command; ``halt_reaction_ms_max``: 待て -> the first command off the swing's pace
(from the servo interface's sent commands); ``halts_during_move``: how many 待て
found the arm moving (``--mate-at`` moves the first); ``halt_fallbacks``: 待て
whose one command failed its check and stopped stepwise.

The measurement bout runs its referee script to the end: under the rules the
hit judge's second point ends the match (best of three; the robot then goes back
to chudan and free, as at 止め), within seconds of the first はじめ here, which
would leave the later 待て / はじめ / 待て free / 止め nothing to act on. So in that
bout (``measurement_bout`` in the JSON says so) the judge's points are counted
afterwards (``score``, ``score_events``: still ending at 2 points) and do not
stop the robot (FightOptions.judge_live False). The decided match follows on
the same station (``--decided-seconds``, 14 s; its figures prefixed
``decided_``): はじめ only, the judge gives its points live, and the second one
ends the match -- ``decided_match_end``, ``decided_strikes_after_end`` (0),
``decided_end_in_chudan_rad_max``, ``decided_end_to_free_s`` (the decision to the
first free command in the byte log), the script's late 止め refused.

``--station sim``: the simulated closed-loop bout (app/bout.py: camera ->
detector -> calibration -> rules -> Announcer -> planner -> RefereeSystem ->
servos) with the referee script はじめ, fight, 待て, はじめ, fight, 待て (free),
はじめ, fight, 止め. Both then make a teach-and-replay round trip on the ICS
emulator. Figures:

* ``announced_before_contact_rate``: strikes whose call started before their
  first contact, over the strikes that touched (1 = every one);
  ``uncalled_strikes``: strikes the planner got without a call (0);
* ``call_latency_ms_max``: request -> call start, in the bout; and
  ``player_latency_ms_max``: the ALSA player's own (``--audio-device``; the
  ALSA ``null`` device plays into nothing where there is no sound card);
* ``halt_latency_ms_max``: 待て -> the servo command no longer changing;
  ``commands_after_halt``: commands after that, before はじめ, that differ from
  the hold command (0);
* ``free_latency_ms_max``: 待て (free) -> the free output (in simulation);
* the score as judged (a point only for a valid hit called with its technique
  before the contact, while fighting);
* ``teach_replay_rms_deg``: a hand motion recorded on the emulator at 50 Hz and
  replayed, RMS from the taught samples.

Prints a table, then ONE JSON line last. In simulation the timings are the
simulation's (the bout runs faster than real time); on HIL they are real time.

    .venv/bin/python benchmarks/match.py [--station hil|sim] [--seconds 180 | --quick]
        [--audio-device null]
"""

import argparse
import dataclasses
import json
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from shunjun_drake.app.bout import BoutOptions, make_bout, play_bout  # noqa: E402
from shunjun_drake.app.fight import FightOptions, fight  # noqa: E402
from shunjun_drake.app.hil import EmulatorProcess, with_port  # noqa: E402
from shunjun_drake.app.match import CalibrationStep, camera_pose_from, fit_opponent, look  # noqa: E402
from shunjun_drake.calibration import apply_calibration  # noqa: E402
from shunjun_drake.calibration.io import save_calibration  # noqa: E402
from shunjun_drake.ics.bus import IcsBus  # noqa: E402
from shunjun_drake.ics.config import IcsServos  # noqa: E402
from shunjun_drake.ics.emulator import IcsEmulator  # noqa: E402
from shunjun_drake.match.announcer import Announcer  # noqa: E402
from shunjun_drake.match.calls import AlsaPlayer, AudioUnavailable, CallConfig, CallTrack, render_clips  # noqa: E402
from shunjun_drake.match.commands import RefereeScript, ScriptEvent, ScriptSource  # noqa: E402
from shunjun_drake.match.figures import StrikeEvent, call_figures, free_figures, halt_figures, judge  # noqa: E402
from shunjun_drake.match.referee import RefereeSystem  # noqa: E402
from shunjun_drake.match.teach import plan_replay, play_on_bus, record_motion, replay_rms_deg  # noqa: E402
from shunjun_drake.planning.model import PlanningModel  # noqa: E402
from shunjun_drake.robot import CHUDAN_RAD, RobotParams, resolve_robot  # noqa: E402
from shunjun_drake.rules import MatchRules  # noqa: E402
from shunjun_drake.station.scenario import load_scenario  # noqa: E402
from tests.test_bout import true_calibration  # noqa: E402


def script(seconds: float) -> list[tuple[float, str]]:
    """はじめ, 待て in the first swing (it starts at 0.3 s), はじめ, fight, 待て, はじめ,
    fight, 待て free, はじめ, fight, 止め."""
    a, b = max(0.3 * seconds, 3.0), max(0.6 * seconds, 5.0)
    return [(0.2, "hajime"), (0.55, "mate"), (1.5, "hajime"), (a, "mate"), (a + 1.0, "hajime"),
            (b, "mate_free"), (b + 1.0, "hajime"), (max(seconds - 2.0, b + 2.0), "yame")]


def hil_script(seconds: float, mate_s: float) -> list[tuple[float, str]]:
    """はじめ, fight, 待て at mate_s, はじめ 1.5 s later, fight, 待て free at 70 %, はじめ 1.5 s
    later, fight, 止め 2.5 s before the end (bout time: the match clock stops while halted,
    so 止め comes at seconds - 6 s of match time: 3 minutes in a 186 s bout)."""
    free_s = max(round(0.7 * seconds, 2), mate_s + 3.0)
    return [(0.5, "hajime"), (mate_s, "mate"), (mate_s + 1.5, "hajime"),
            (free_s, "mate_free"), (free_s + 1.5, "hajime"), (seconds - 2.5, "yame")]


HIL_KEYS = ("announced_before_contact_rate", "uncalled_strikes", "calls", "call_latency_ms_max",
            "halt_reaction_ms_max", "halt_latency_ms_max", "halts", "halts_during_move",
            "halt_fallbacks", "commands_after_halt", "commands_before_hold_max",
            "free_latency_ms_max", "frees", "commands_before_free_max", "servo_update_ms",
            "halt_figures_from", "score", "score_events", "match_end", "referee_commands",
            "referee_mode", "strikes", "valid_hits", "verdicts", "bout_s", "wall_s",
            "real_time_factor", "lag_dropped_s", "bus_failures", "safe_stop", "servo_mode")


#: The decided match's figures (prefixed ``decided_``).
DECIDED_KEYS = ("match_end", "judge_points", "score", "strikes", "strikes_after_end",
                "referee_commands", "referee_mode", "servo_mode", "end_to_free_s",
                "end_in_chudan_rad_max", "bout_s", "safe_stop")


def _write_script(path: Path, events) -> Path:
    path.write_text("events:\n" + "".join(f"  - {{time_s: {t}, command: {c}}}\n"
                                          for t, c in events))
    return path


def hil_figures(seconds: float, seed: int, mate_s: float, decided_s: float) -> dict:
    """The scripted match on the HIL station (see the module docstring): the measurement
    bout (the judge's decision does not end it), then the decided match."""
    scenario = load_scenario("hil")
    with tempfile.TemporaryDirectory(prefix="bench_match_") as tmp:
        cal = save_calibration(true_calibration(scenario.robot), Path(tmp) / "truth.yaml")
        scenario = dataclasses.replace(scenario, calibration=str(cal))
        script = _write_script(Path(tmp) / "referee.yaml", hil_script(seconds, mate_s))
        byte_log = Path(tmp) / "bytes.log"
        with EmulatorProcess(seed=seed, byte_log=byte_log) as emu:
            figures = fight(with_port(scenario, emu.port),
                            FightOptions(duration_s=seconds, seed=seed, referee_script=script,
                                         byte_log=byte_log, judge_live=False))
        out = {"measurement_bout": "the referee script runs to its end: the judge's points "
                                   "are counted afterwards and do not end it",
               **{k: figures.get(k) for k in HIL_KEYS}}
        if decided_s > 0:
            out.update(decided_figures(scenario, seed, decided_s, Path(tmp)))
    return out


def decided_figures(scenario, seed: int, seconds: float, tmp: Path) -> dict:
    """The match as the rules end it: はじめ, and a 止め 1 s before the bout's end that the
    judge's second point should make needless (refused: the match has ended)."""
    script = _write_script(tmp / "decided.yaml", [(0.5, "hajime"), (seconds - 1.0, "yame")])
    byte_log = tmp / "decided_bytes.log"
    with EmulatorProcess(seed=seed, byte_log=byte_log) as emu:
        figures = fight(with_port(scenario, emu.port),
                        FightOptions(duration_s=seconds, seed=seed, referee_script=script,
                                     byte_log=byte_log))
    return {f"decided_{k}": figures.get(k) for k in DECIDED_KEYS}


def bout_figures(seconds: float, seed: int) -> dict:
    scenario = load_scenario("diagrams/sim_camera.yaml")
    cal = true_calibration(scenario.robot)
    robot = apply_calibration(resolve_robot(scenario.robot), cal)
    seen = look(scenario, CalibrationStep(cal, robot, 0, 0, 0, 0, 0, 0, None))
    model = PlanningModel(robot, opponent=fit_opponent(seen.targets_A),
                          camera_pose=camera_pose_from(cal))
    config = CallConfig()
    clips = render_clips(config)
    announcer = Announcer(config, clips, track=CallTrack(clips))
    events = script(seconds)
    referee = RefereeSystem(robot, CHUDAN_RAD, model=model, sources=[ScriptSource(RefereeScript(
        [ScriptEvent(t, c) for t, c in events]))])
    # the measurement bout: the script runs to its end, the score judged afterwards
    options = BoutOptions(seed=seed, duration_s=seconds, each_technique=0, judge_live=False)
    bout = make_bout(scenario, cal, robot, model, options=options, announcer=announcer,
                     referee=referee, rules=MatchRules(techniques=["men", "kote", "do", "tsuki"]))
    t0 = time.perf_counter()
    result = play_bout(bout, options)
    wall = time.perf_counter() - t0
    strikes = [StrikeEvent(i + 1, s.technique,
                           s.outcome.first_hit_time_s if s.outcome else math.nan,
                           bool(s.outcome and s.outcome.result == "valid_hit"))
               for i, s in enumerate(result.strikes)]
    ref = result.referee
    times, commands = result.commands
    clock = judge(result.calls, strikes, ref)
    out = {**call_figures(result.calls, strikes), **halt_figures(ref, times, commands),
           **free_figures(ref)}
    out.update(score_us=clock.points["us"], score_them=clock.points["them"],
               valid_hits=result.valid_hits, strikes=len(result.strikes),
               referee_commands=[c.command for c in ref.commands], final_mode=ref.mode,
               bout_s=round(result.sim_s, 2), bout_wall_s=round(wall, 1))
    return out


def player_figures(device: str) -> dict:
    config = CallConfig(device=device)
    clips = render_clips(config)
    try:
        player = AlsaPlayer(config, clips)
    except AudioUnavailable as e:
        return {"player_latency_ms_max": None, "audio": f"unavailable: {e}"[:120]}
    try:
        lat = []
        for t in ("men", "kote", "do", "tsuki") * 3:
            lat.append(player.play(t) * 1e3)
            time.sleep(0.05)
    finally:
        player.close()
    return {"player_latency_ms_max": round(max(lat), 2),
            "player_latency_ms_median": round(float(np.median(lat)), 2), "audio": device}


def teach_figures() -> dict:
    config = IcsServos()
    maps = config.joint_maps()
    home = np.array(CHUDAN_RAD)
    sweep = np.array([0.35, 0.5, -0.4, 0.6, 0.5])
    state = {"start": math.inf}

    def hand(sid, now):
        t = min(max(now - state["start"], 0.0), 2.0)
        return maps[sid].to_ics(float(home[sid] + sweep[sid] * 0.5 * (1 - math.cos(math.pi * t))))

    with IcsEmulator(hand=hand) as emu, IcsBus(emu.port, config.baudrate) as bus:
        for j, sid in enumerate(config.ids):
            bus.set_position(sid, maps[j].to_ics(home[j]))
        for s in emu.servos.values():
            s.position_ics = float(s.target_ics)
        state["start"] = time.perf_counter()
        motion = record_motion(bus, config, "bench", duration_s=2.0)
        traj = plan_replay(motion, PlanningModel(RobotParams()), motion.positions_rad[-1])
        _, replayed = play_on_bus(bus, config, traj)
    return {"teach_rate_hz": round(motion.rate_hz, 1),
            "teach_replay_rms_deg": round(replay_rms_deg(motion.positions_rad, replayed), 3)}


def main() -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--station", choices=("hil", "sim"), default="hil",
                   help="the bout on hardware in the loop (real time) or in simulation")
    p.add_argument("--seconds", type=float, default=None,
                   help="bout time [s] (default hil 186: the rules' 3 minutes of match time, "
                        "3 s halted, 3 s before and after; sim 20)")
    p.add_argument("--quick", action="store_true", help="a 20 s bout (a check, not the figure)")
    p.add_argument("--mate-at", type=float, default=None,
                   help="hil: the 待て's time [s] (default 40%% of the match)")
    p.add_argument("--decided-seconds", type=float, default=14.0,
                   help="hil: the decided match's bout [s] (はじめ, then the judge's second "
                        "point ends it; 止め 1 s before the end; 0: not run)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--audio-device", default="null", help="ALSA device for the player's figure")
    args = p.parse_args()
    if args.station == "hil":
        seconds = 20.0 if args.quick else (args.seconds or 186.0)
        figures = {"station": "hil", **hil_figures(seconds, args.seed,
                                                   args.mate_at or round(0.4 * seconds, 2),
                                                   args.decided_seconds)}
    else:
        figures = {"station": "sim", **bout_figures(args.seconds or 20.0, args.seed)}
    figures.update(player_figures(args.audio_device))
    figures.update(teach_figures())
    figures = {k: round(v, 3) if isinstance(v, float) else v for k, v in figures.items()}
    for k, v in figures.items():
        print(f"  {k:<32} {v}")
    return figures


if __name__ == "__main__":
    print(json.dumps(main()))
