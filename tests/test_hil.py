"""Hardware in the loop: the real station over the ICS emulator in another process, a camera
rendering the mirror, the geometry hit judge, and the faults (a killed emulator, a stalled
camera).

The bouts run in real time against `shunjun servo emulate` on a pty, every byte through
pyserial and the IcsServoInterface; the controller uses the simulation's true calibration
(tests/test_bout.py's), so a bout needs no calibration run first.
"""

import dataclasses
import json
import logging
import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, TrajectorySource, VectorLogSink

from shunjun_drake.app.fight import FightOptions, fight, out_of_limit_commands, rule_violations
from shunjun_drake.app.hil import EMULATOR_PORT, EmulatorProcess, needs_emulator, with_port
from shunjun_drake.calibration.io import save_calibration
from shunjun_drake.calibration.samples import read_samples
from shunjun_drake.camera.config import MirrorCamera, NoCamera
from shunjun_drake.camera.frames import Intrinsics, empty_frame
from shunjun_drake.camera.status import FrameGate
from shunjun_drake.cli import main
from shunjun_drake.errors import ConfigError
from shunjun_drake.hits import classify_strike
from shunjun_drake.hits_geometry import GeometryJudge, stopped_at_first_touch
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.resources import scenario_path
from shunjun_drake.robot import CHUDAN_RAD, nominal, resolve_robot
from shunjun_drake.rules import MatchRules
from shunjun_drake.runlog import read_log
from shunjun_drake.station import Scenario, load_scenario, make_station
from tests.reference_strike import hand_planned_men
from tests.test_bout import true_calibration

#: The tests' servo reply margin [s] and retries: generous, so that a busy machine's late
#: emulator is waited for instead of counted as a miss (the shipped hil.yaml's stay).
BUS_TIMEOUT_S, BUS_RETRIES = 0.5, 3


# --------------------------------------------------------------------------- fast
def test_hil_scenario_is_the_real_station_over_the_emulator_with_a_mirror_camera():
    scenario = load_scenario("hil")
    assert isinstance(scenario.servos, IcsServos) and scenario.servos.port == EMULATOR_PORT
    assert isinstance(scenario.camera, MirrorCamera)
    assert needs_emulator(scenario) and not needs_emulator(load_scenario("real"))
    moved = with_port(scenario, "/dev/pts/99")
    assert moved.servos.port == "/dev/pts/99" and scenario.servos.port == EMULATOR_PORT
    with pytest.raises(ConfigError, match="!IcsServos"):
        with_port(load_scenario("sim"), "/dev/pts/99")


def test_a_mirror_camera_needs_the_real_station():
    with pytest.raises(ConfigError, match="camera.*MirrorCamera renders the real station"):
        load_scenario("sim", overrides="camera: !MirrorCamera {}")
    with pytest.raises(ConfigError, match="stop_after_s"):
        load_scenario("hil", overrides="camera: !MirrorCamera {stop_after_s: -1}")


@pytest.mark.parametrize("aim, expected", [("valid", "valid_hit"), ("wrong_part", "wrong_part"),
                                           ("miss", "miss")])
def test_geometry_judge_agrees_with_the_simulated_hit_monitor(aim, expected):
    """The same strike on the simulated station: its contact results and the signed
    distances over its logged motion give the same verdict, part and time."""
    scenario = Scenario()
    traj, _, t_strike = hand_planned_men(scenario, resolve_robot(scenario.true_robot), aim=aim)
    station = make_station(scenario)
    builder = DiagramBuilder()
    builder.AddSystem(station)
    source = builder.AddSystem(TrajectorySource(traj))
    builder.Connect(source.get_output_port(), station.GetInputPort("position"))
    sink = builder.AddSystem(VectorLogSink(10, publish_period=0.01))
    builder.Connect(station.GetOutputPort("plant_state"), sink.get_input_port())
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(traj.end_time() + 0.3)
    monitor = list(station.GetOutputPort("contacts").Eval(
        station.GetMyContextFromRoot(simulator.get_context())))
    log = sink.FindLog(simulator.get_context())
    judge = GeometryJudge.for_station(station)
    geometric = judge.contacts(log.sample_times(), log.data().T)
    assert classify_strike(geometric, "men").result == classify_strike(monitor, "men").result \
        == expected
    assert [(c.arm_part, c.other_part) for c in geometric] == \
        [(c.arm_part, c.other_part) for c in monitor]
    for g, m in zip(geometric, monitor):
        assert abs(g.time_s - m.time_s) <= 0.011            # one log period
        assert abs(g.tip_distance_m - m.tip_distance_m) < 0.005
        assert g.distance_m <= 0.0
    if expected == "valid_hit":
        assert abs(geometric[0].time_s - t_strike) < 0.1
    # The arm in chudan touches nothing; the judge's verdict per strike window.
    assert judge.touching(np.asarray(CHUDAN_RAD) + station.plant_robot.offsets) == []
    assert judge.judge(log.sample_times(), log.data().T, [("men", 0.0, 99.0)])[0].result \
        == expected


def test_geometry_judge_leaves_out_a_glitched_reading_not_motion():
    """One sample into the men and back is a reading glitch; the same jump that stays is
    a hit, however fast it came."""
    scenario = load_scenario("hil")
    robot = resolve_robot(scenario.true_robot)
    judge = GeometryJudge(robot, opponent=scenario.opponent, camera_pose=scenario.camera_pose)
    home = np.asarray(CHUDAN_RAD) + robot.offsets
    into_men = home + [0.0, 0.0, -0.1, 0.0, 0.0]       # the shinai's valid part in the men
    t = np.arange(5) * 0.01
    assert judge.contacts(t, [home, home, into_men, home, home]) == []
    assert judge.glitches == 1
    stays = judge.contacts(t, [home, home, into_men, into_men, into_men])
    assert judge.glitches == 0
    assert [(c.arm_part, c.other_part) for c in stays] == [("shinai_valid", "men")]
    # first seen at 0.02 s; it began on the way there from the home posture of 0.01 s
    assert 0.01 < stays[0].time_s < 0.02
    assert judge.pair_distance(home, *_pair(judge, "shinai_valid", "men")) > 0.0


def _pair(judge, arm_part, opponent_part):
    """The (arm, opponent) GeometryIds of two parts' names."""
    names = judge._parts.names
    (a,) = [g for g, (_, part) in names.items() if g in judge._parts.arm and part == arm_part]
    (b,) = [g for g, (model, part) in names.items()
            if model == "opponent" and part == opponent_part]
    return a, b


#: Two readings of a kote 20 ms apart from a HIL bout (servo angles [rad]; the reply in
#: between came too): before, the shinai clear of the opponent; after, 24 mm through the
#: kote and 15 mm into the forearm it is worn on.
KOTE_BEFORE_RAD = [-0.99706, -1.2641, 2.28167, -0.79168, -1.60751]
KOTE_THROUGH_RAD = [-1.0165, -1.29767, 2.28344, -0.87415, -1.70824]


def test_the_mirror_judge_orders_touches_by_when_they_began_between_readings():
    """A kote whose first touching reading is through the kote and into the forearm met the
    kote first: the judge places each episode's start between the readings, so the shinai
    is stopped at the kote (a valid hit), not judged a foul on the forearm it reached in
    the mirror after that."""
    scenario = load_scenario("hil")
    robot = resolve_robot(scenario.true_robot)
    judge = GeometryJudge(robot, opponent=scenario.opponent, camera_pose=scenario.camera_pose)
    before = np.asarray(KOTE_BEFORE_RAD) + robot.offsets
    through = np.asarray(KOTE_THROUGH_RAD) + robot.offsets
    assert judge.touching(before) == []
    seen = {judge._parts.names[b][1]: d for a, b, d, _ in judge.touching(through)
            if judge._parts.names[a][1] == "shinai_valid"}
    assert seen["kote"] < -0.02 and seen["forearm"] < -0.01     # both touched in one reading

    t = [1.00, 1.02]
    contacts = judge.contacts(t, [before, through])
    by_part = {c.other_part: c for c in contacts}
    assert {"kote", "forearm"} <= set(by_part)
    kote, forearm = by_part["kote"].time_s, by_part["forearm"].time_s
    assert 1.00 < kote < forearm <= 1.02
    # each start is where that pair first touches on the line between the readings
    s = np.linspace(0.0, 1.0, 2001)
    for part, start in (("kote", kote), ("forearm", forearm)):
        d = np.array([judge.pair_distance(before + x * (through - before),
                                          *_pair(judge, "shinai_valid", part)) for x in s])
        first = t[0] + s[np.argmax(d <= 0.0)] * (t[1] - t[0])
        assert abs(start - first) <= judge.onset_tolerance_s + 1e-5
    assert forearm - kote > 0.002      # the kote ~2.5 ms of the 20 ms sooner
    verdict = classify_strike(stopped_at_first_touch(contacts), "kote")
    assert verdict.result == "valid_hit", verdict.message
    # Judged at the reading (both touches at 1.02 s), the same motion was a foul.
    at_reading = [dataclasses.replace(c, time_s=1.02) for c in contacts]
    assert classify_strike(stopped_at_first_touch(at_reading), "kote").result == "foul"
    with pytest.raises(ValueError, match="onset_tolerance_s"):
        GeometryJudge(robot, opponent=scenario.opponent, onset_tolerance_s=0.0)


def test_frame_gate_passes_targets_from_fresh_frames_only(caplog):
    one = Intrinsics(1, 1, 1.0, 1.0, 0.0, 0.0)
    builder = DiagramBuilder()
    frame = builder.AddSystem(ConstantValueSource(AbstractValue.Make(empty_frame(one, one, 0.2))))
    targets = builder.AddSystem(ConstantValueSource(AbstractValue.Make(["men", "do"])))
    gate = builder.AddSystem(FrameGate(max_age_s=0.5))
    # One that acts only on a frame at most 0.3 s old (a bout's decide_within_s).
    prompt = builder.AddSystem(FrameGate(max_age_s=0.5, decide_within_s=0.3))
    for g in (gate, prompt):
        builder.Connect(frame.get_output_port(), g.GetInputPort("camera_frame"))
        builder.Connect(targets.get_output_port(), g.GetInputPort("targets"))
    simulator = Simulator(builder.Build())
    context = gate.GetMyContextFromRoot(simulator.get_mutable_context())
    prompt_context = prompt.GetMyContextFromRoot(simulator.get_mutable_context())
    simulator.AdvanceTo(0.45)
    assert prompt.GetOutputPort("targets").Eval(prompt_context) == ["men", "do"]
    simulator.AdvanceTo(0.6)
    assert gate.GetOutputPort("targets").Eval(context) == ["men", "do"]
    assert prompt.GetOutputPort("targets").Eval(prompt_context) == []
    assert prompt.GetOutputPort("camera_status").Eval(prompt_context).fresh
    status = gate.GetOutputPort("camera_status").Eval(context)
    assert status.fresh and status.stalls == 0 and abs(status.age_s - 0.4) < 1e-9
    with caplog.at_level(logging.WARNING):
        simulator.AdvanceTo(1.5)
    assert gate.GetOutputPort("targets").Eval(context) == []
    status = gate.GetOutputPort("camera_status").Eval(context)
    assert not status.fresh and status.stalls == 1
    assert status.stale_since_s == pytest.approx(0.7)     # frame time + max age
    assert status.stale_s == pytest.approx(1.5 - 0.7, abs=0.06)  # to the last check
    assert "holding in chudan" in status.message
    assert any("camera not delivering" in r.message for r in caplog.records)
    with pytest.raises(ValueError, match="decide_within_s"):
        FrameGate(max_age_s=0.5, decide_within_s=0.6)


def test_rule_and_limit_checks_of_a_bout():
    rules = MatchRules()
    S = type("S", (), {})

    def strike(technique, t):
        s = S()
        s.technique, s.start_s = technique, t
        return s
    ok = [strike("men", 0.0), strike("kote", 1.0), strike("do", 2.0), strike("men", 5.5)]
    assert rule_violations(ok, rules) == 0
    # the same technique within 3 s, and a fourth attack within the combination's rest
    assert rule_violations([strike("men", 0.0), strike("men", 2.0)], rules) == 1
    assert rule_violations(ok[:3] + [strike("men", 4.0)], rules) == 1
    robot = nominal()
    q = np.tile(np.asarray(CHUDAN_RAD)[:, None], (1, 4))
    q[0, 2] = robot.upper[0] + 0.01
    assert out_of_limit_commands((np.arange(4), q), robot) == 1


def test_a_bout_on_the_real_station_needs_a_camera_and_a_calibration():
    hil = load_scenario("hil")
    with pytest.raises(ConfigError, match="--motion"):
        fight(dataclasses.replace(load_scenario("real"), camera=NoCamera()), FightOptions())
    with pytest.raises(ConfigError, match="calibration"):
        fight(with_port(hil, "/dev/pts/99"), FightOptions())


def test_run_refuses_self_calibrate_and_fault_rate_without_their_parts(capsys, tmp_path):
    # The shipped `real` without its camera (its block runs to the next top-level key).
    lines = scenario_path("real").read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("camera:"))
    end = next(i for i in range(start + 1, len(lines)) if lines[i][:1] not in (" ", "#", ""))
    no_camera = tmp_path / "real_no_camera.yaml"
    no_camera.write_text("\n".join(lines[:start] + ["camera: !NoCamera {}"] + lines[end:]) + "\n")
    assert main(["run", "--scenario", str(no_camera), "--self-calibrate"]) == 1
    assert "--self-calibrate" in capsys.readouterr().err
    assert main(["run", "--scenario", "real", "--port", "/dev/null", "--fault-rate", "0.1"]) \
        == 1
    assert "--emulate" in capsys.readouterr().err


# --------------------------------------------------------------------------- bouts
@pytest.fixture
def hil_calibrated(tmp_path):
    """The hil scenario with the simulation's true calibration (no collection needed)."""
    scenario = load_scenario("hil")
    path = save_calibration(true_calibration(scenario.robot), tmp_path / "truth.yaml")
    servos = dataclasses.replace(scenario.servos, timeout_s=BUS_TIMEOUT_S, retries=BUS_RETRIES)
    return dataclasses.replace(scenario, calibration=str(path), servos=servos)


@pytest.mark.slow
def test_hil_bout_hits_and_holds_when_the_camera_stalls(hil_calibrated):
    """A short bout over the emulator in another process: the strikes the camera chose hit
    (judged from the mirror's geometry); the camera stops at 6 s: no strike starts from
    then on, the arm holds in chudan, and the figures say so."""
    stop = 6.0
    scenario = dataclasses.replace(hil_calibrated,
                                   camera=MirrorCamera(rate_hz=10.0, color_width=320,
                                                       color_height=240, stop_after_s=stop))
    with EmulatorProcess() as emu:
        figures = fight(with_port(scenario, emu.port), FightOptions(duration_s=9.0))
    details = figures["strike_details"]
    assert len(details) >= 3 and figures["valid_hits"] == len(details), figures
    assert figures["rule_violations"] == 0 and figures["bus_failures"] == 0
    assert figures["out_of_limit_commands"] == 0 and not figures["safe_stop"]
    assert max(d["start_s"] for d in details) < stop + 0.5   # the frame gate's max age
    assert figures["camera_stalls"] == 1 and not figures["camera_fresh"]
    assert figures["camera_stale_s"] > 2.0 and "holding in chudan" in figures["camera_status"]
    assert figures["frame_to_command_sim_median_ms"] < 120
    assert "ICS emulator" in emu.summary


def test_emulator_killed_mid_strike_is_a_safe_stop_reported(hil_calibrated):
    """SIGKILL to the emulator while a strike runs: the servo interface latches its safe
    stop, the bout ends there, the strike is marked interrupted and the JSON says why."""
    killed = {}
    with EmulatorProcess() as emu:
        def during(t, busy):
            if busy and not killed:
                killed.setdefault("t", t + 0.2)
            if killed and t >= killed["t"] and emu.running:
                emu.kill()
        figures = fight(with_port(hil_calibrated, emu.port),
                        FightOptions(duration_s=8.0, settle_s=0.3), during=during)
    assert figures["safe_stop"] and figures["servo_mode"] == "safe_stop_hold"
    assert killed["t"] <= figures["safe_stop_time_s"] < killed["t"] + 0.5
    assert figures["bout_s"] < 8.0                 # it ended at the stop
    assert "port failed" in figures["last_error"]
    assert figures["interrupted_strikes"] == 1
    assert figures["strike_details"][-1]["interrupted"]
    assert figures["out_of_limit_commands"] == 0


@pytest.mark.slow
def test_run_starts_the_emulator_for_the_hil_scenario(capsys):
    """`port: emulator`: `shunjun run --scenario hil` starts `shunjun servo emulate` in
    another process and runs on its pty; --motion plays one motion open loop."""
    code = main(["run", "--scenario", "hil", "--motion", "home", "--hold", "0.3"])
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0 and figures["backend"] == "ics" and figures["completed"]
    assert figures["mode"] == "running" and sum(figures["failures"]) == 0
    assert figures["transactions"][0] > 100        # 100 Hz over the soft start and the hold


@pytest.mark.slow
def test_run_on_hil_with_a_referee_script_calls_halts_and_resumes(capsys, tmp_path):
    """`shunjun run --scenario hil --referee-script`: はじめ, 待て in the first swing, はじめ,
    止め. Every strike is called before its contact; after the 待て the servo interface's
    commands decelerate at once and, once at rest, do not change until はじめ; はじめ
    resumes the fight; calls, commands and score are in the log, the calls' WAV beside it."""
    scenario = load_scenario("hil")
    cal = save_calibration(true_calibration(scenario.robot), tmp_path / "truth.yaml")
    yaml = tmp_path / "hil.yaml"
    yaml.write_text(scenario_path("hil").read_text().replace('calibration: ""',
                                                              f'calibration: "{cal}"'))
    script = tmp_path / "referee.yaml"
    script.write_text("events:\n  - {time_s: 0.5, command: hajime}\n"
                      "  - {time_s: 2.3, command: mate}\n  - {time_s: 3.5, command: hajime}\n"
                      "  - {time_s: 8.0, command: yame}\n")
    log_path = tmp_path / "run.mcap"
    code = main(["run", "--scenario", str(yaml), "--referee-script", str(script),
                 "--duration", "9", "--log", str(log_path)])
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0, figures
    # the script's commands, and the hit judge's points as it gave them (best of three:
    # a second point ends the match, and the script's 止め is refused)
    commands = figures["referee_commands"]
    points = [c for c in commands if c.endswith("point_us")]
    decided = figures["judge_points"] == 2
    assert [c for c in commands if c not in points][:3] == ["0.50 hajime", "2.30 mate",
                                                            "3.50 hajime"]
    assert commands[-1] == "8.00 yame" + (" (refused)" if decided else "")
    assert len(points) == figures["judge_points"] == figures["score"]["us"]
    assert figures["referee_mode"] == "ended" and figures["servo_mode"] == "free"
    assert figures["calls"] == figures["strikes"] >= 2 and figures["uncalled_strikes"] == 0
    assert figures["announced_before_contact_rate"] == 1.0
    # The 待て caught the first swing: the stop began within the referee's and the
    # servos' periods, the arm came to rest within the acceleration limits, then held.
    assert figures["halts_during_move"] >= 1
    assert figures["halt_reaction_ms_max"] <= 20.0
    assert 0 < figures["halt_latency_ms_max"] < 400.0
    assert figures["commands_after_halt"] == 0
    starts = [d["start_s"] for d in figures["strike_details"]]
    assert not [t for t in starts if 2.3 < t < 3.5]            # no strike while halted
    assert [t for t in starts if 3.5 < t < 8.0]                # はじめ resumed the fight
    # The halted swing scores nothing; the valid hits after はじめ do.
    assert figures["strike_details"][0]["result"] != "valid_hit"
    assert figures["score"]["them"] == 0 and 1 <= figures["score"]["us"] <= figures["valid_hits"]
    assert (tmp_path / "run.calls.wav").stat().st_size > 1000
    data = read_log(log_path)
    topics = [m.topic for m in data.messages]
    assert topics.count("/match/referee") == len(commands)
    assert topics.count("/match/score") == 1
    assert topics.count("/match/call") == figures["calls"]


def test_the_mirror_judge_stops_the_shinai_where_it_first_meets_the_opponent():
    """The mirror's shinai follows through where a real dō would stop it: its later touch
    of the body behind is not a foul, a touch before or with the first one still is."""
    from shunjun_drake.hits import Contact

    def c(t, arm, other):
        return Contact(t, arm, "opponent", other, -0.001, tip_distance_m=0.05)

    through = [c(1.00, "shinai_valid", "do"), c(1.04, "shinai_valid", "body")]
    assert classify_strike(through, "do").result == "foul"          # judged as the mirror moved
    assert classify_strike(stopped_at_first_touch(through), "do").result == "valid_hit"
    before = [c(0.90, "tsuba", "body")] + through                   # the arm hit the body first
    assert classify_strike(stopped_at_first_touch(before), "do").result == "foul"
    together = [c(1.00, "shinai_valid", "do"), c(1.00, "shinai_shaft", "body")]
    assert classify_strike(stopped_at_first_touch(together), "do").result == "foul"
    missed = [Contact(1.0, "elbow_servo", "stand", "post", -0.001)]
    assert stopped_at_first_touch(missed) == missed                 # no touch of the opponent
def test_a_hil_run_log_is_summarized_and_replayed(tmp_path, capsys):
    """`shunjun run --scenario hil` (the emulator started for it) writes a log whose
    summary times each strike from its frame to its first servo command, and which replays
    exactly: the detections and decisions depend only on the logged frames, angles and busy
    flags, not on the bus's timing."""
    scenario = load_scenario("hil")
    calibration = save_calibration(true_calibration(scenario.robot), tmp_path / "truth.yaml")
    hil = tmp_path / "hil.yaml"
    text = scenario_path("hil").read_text()
    assert "timeout_s: 0.04" in text and "retries: 1" in text
    hil.write_text(text.replace('calibration: ""', f'calibration: "{calibration}"')
                   .replace("timeout_s: 0.04", f"timeout_s: {BUS_TIMEOUT_S}")
                   .replace("retries: 1", f"retries: {BUS_RETRIES}"))
    log = tmp_path / "hil.mcap"
    assert main(["run", "--scenario", str(hil), "--duration", "6", "--log", str(log)]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(["log", "summary", str(log)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    f2c = summary["frame_to_command_ms"]
    assert f2c["count"] == figures["strikes"] >= 1
    # the same strikes timed the same way as the bout's own monitor, in run time
    assert f2c["median"] == pytest.approx(figures["frame_to_command_sim_median_ms"], abs=1.0)
    assert 0 < f2c["wall_median"] < math.inf   # measured (its ms: benchmarks/, not a test)
    assert main(["replay", str(log)]) == 0
    replayed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert replayed["replay_reproduced_rate"] == 1.0 and replayed["decisions"] >= 1


def test_perceive_snapshot_of_the_hil_scenario_opens_no_servo_port(tmp_path, capsys):
    """A snapshot renders the camera's scene at the scenario's initial posture without the
    servos, so `port: emulator` needs no emulator there (nothing opens a port by that
    name)."""
    assert main(["perceive", "snapshot", "--scenario", "hil", "-o",
                 str(tmp_path / "snap.png")]) == 0
    out = capsys.readouterr().out
    assert all(k in out for k in ("men", "kote", "do")) and (tmp_path / "snap.png").exists()


@pytest.mark.slow
def test_calibrate_collect_starts_the_emulator_for_the_hil_scenario(tmp_path, capsys):
    """`shunjun calibrate collect --scenario hil` drives the arm over the emulator started
    for it (as `shunjun run` does), not a port named `emulator`."""
    out = tmp_path / "samples.csv"
    assert main(["calibrate", "collect", "--scenario", "hil", "-o", str(out), "-n", "8",
                 "--no-log"]) == 0
    _, samples = read_samples(out)
    assert len(samples) >= 6   # a pose whose marker is hidden is skipped
