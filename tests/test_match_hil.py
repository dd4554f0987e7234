"""A legal match on hardware in the loop (slow: real time over the ICS emulator in another
process): the scripted match's figures read from the emulator's byte log, and the
operator's `quit` key ending `shunjun run` early through a real terminal."""

import json
import os
import pty
import select
import sys
import time
from pathlib import Path

import pytest

from shunjun_drake.app.fight import FightOptions, fight
from shunjun_drake.app.hil import EmulatorProcess, with_port
from shunjun_drake.calibration.io import save_calibration
from shunjun_drake.resources import scenario_path
from shunjun_drake.station import load_scenario
from tests.test_bout import true_calibration
from tests.test_match_referee import read_until

#: はじめ, fight, 待て, はじめ, fight, 待て free, はじめ, fight, 止め [s].
SCRIPT = [(0.5, "hajime"), (3.0, "mate"), (4.0, "hajime"), (7.0, "mate_free"), (8.0, "hajime"),
          (11.0, "yame")]


def hil_with_calibration(tmp_path) -> Path:
    """diagrams/hil.yaml with the simulation's true calibration (no calibration run)."""
    scenario = load_scenario("hil")
    cal = save_calibration(true_calibration(scenario.robot), tmp_path / "truth.yaml")
    yaml = tmp_path / "hil.yaml"
    yaml.write_text(scenario_path("hil").read_text().replace('calibration: ""',
                                                              f'calibration: "{cal}"'))
    return yaml


@pytest.mark.slow
def test_a_scripted_hil_match_halts_frees_and_scores_by_the_emulators_byte_log(tmp_path):
    """By the bytes the emulator got, each 待て's servo commands stop changing at the servo
    interface's first update after it (one brake command, then kept until はじめ), the 待て
    free's free commands go out at that update too, and every point carries the match
    time of its hit. (The latencies in ms are benchmarks/match.py's figures: they depend
    on the machine's load, and are not asserted here.)"""
    scenario = load_scenario(str(hil_with_calibration(tmp_path)))
    script = tmp_path / "referee.yaml"
    script.write_text("events:\n" + "".join(f"  - {{time_s: {t}, command: {c}}}\n"
                                            for t, c in SCRIPT))
    byte_log = tmp_path / "bytes.log"
    with EmulatorProcess(byte_log=byte_log) as emu:
        figures = fight(with_port(scenario, emu.port),
                        FightOptions(duration_s=12.0, referee_script=script, byte_log=byte_log,
                                     judge_live=False))     # the script runs to its end
    assert figures["halt_figures_from"] == "emulator byte log"
    assert [c.split()[1] for c in figures["referee_commands"]] == [c for _, c in SCRIPT]
    assert figures["halts"] == 2 and figures["frees"] == 1
    assert figures["commands_before_hold_max"] <= 1 and figures["commands_after_halt"] == 0
    assert figures["commands_before_free_max"] <= 1
    assert 0.0 < figures["halt_latency_ms_max"] and 0.0 < figures["free_latency_ms_max"]
    assert figures["announced_before_contact_rate"] == 1.0 and figures["uncalled_strikes"] == 0
    assert figures["safe_stop"] is False and figures["referee_mode"] == "ended"
    points = [e for e in figures["score_events"] if " point " in e]
    assert len(points) == figures["score"]["us"] >= 1
    for e in points:                 # "match-time (bout B s) point us men"
        match_s, bout_s = float(e.split()[0]), float(e.split()[2])
        assert 0.0 < match_s < bout_s


@pytest.mark.slow
def test_on_hil_the_judges_second_point_ends_the_match_as_yame_does(tmp_path):
    """Best of three on hardware in the loop: the hit judge's second point ends the match
    at once -- no strike after it, back in chudan, the servos free by the emulator's own
    record -- long before the script's 止め, which is refused."""
    scenario = load_scenario(str(hil_with_calibration(tmp_path)))
    script = tmp_path / "referee.yaml"
    script.write_text("events:\n  - {time_s: 0.5, command: hajime}\n"
                      "  - {time_s: 13.0, command: yame}\n")
    with EmulatorProcess() as emu:
        figures = fight(with_port(scenario, emu.port),
                        FightOptions(duration_s=14.0, referee_script=script))
    assert figures["judge_points"] == 2 and figures["score"] == {"us": 2, "them": 0}
    assert figures["match_end"].endswith("us reached 2 points")
    end_bout_s = float(figures["match_end"].split()[2])
    assert end_bout_s < 12.0 and figures["strikes_after_end"] == 0
    assert all(d["start_s"] < end_bout_s for d in figures["strike_details"])
    assert figures["referee_commands"][-2:] == [f"{end_bout_s:.2f} yame",
                                                "13.00 yame (refused)"]
    assert figures["referee_mode"] == "ended" and figures["servo_mode"] == "free"
    assert figures["safe_stop"] is False


@pytest.mark.slow
def test_the_quit_key_ends_shunjun_run_early(tmp_path):
    """`shunjun run` on a terminal: h starts the fight, q (safe stop and quit) ends the
    60 s bout at once, back in chudan and free; the JSON line says so."""
    yaml = hil_with_calibration(tmp_path)
    pid, fd = pty.fork()
    if pid == 0:  # the child: `shunjun run` on a real terminal
        os.execvpe(sys.executable, [sys.executable, "-m", "shunjun_drake.cli", "run",
                                    "--scenario", str(yaml), "--duration", "60",
                                    "--log", str(tmp_path / "run.mcap")],
                   dict(os.environ, PYTHONPATH=os.getcwd()))
    out = ""
    try:
        out += read_until(fd, "Ctrl-C", timeout_s=120.0)         # the keys on screen
        out += read_until(fd, "fighting for", timeout_s=120.0)
        time.sleep(2.0)
        os.write(fd, b"h")
        out += read_until(fd, "key h: hajime")
        time.sleep(3.0)
        os.write(fd, b"q")
        out += read_until(fd, "key q: quit")
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if select.select([fd], [], [], 0.1)[0]:
                try:
                    out += os.read(fd, 65536).decode(errors="replace")
                except OSError:
                    pass
        else:
            raise AssertionError(f"shunjun run did not quit; screen: {out[-800:]}")
        while True:           # what is left on the terminal
            try:
                if not select.select([fd], [], [], 0.2)[0]:
                    break
                chunk = os.read(fd, 65536)
            except OSError:
                break
            if not chunk:
                break
            out += chunk.decode(errors="replace")
    finally:
        os.close(fd)
    line = next(x for x in reversed(out.splitlines()) if x.strip().startswith("{"))
    figures = json.loads(line[line.index("{"):])
    assert figures["bout_s"] < 30.0          # bout time: it ended long before its 60 s
    # The operator's keys, in order; the live judge's points (a strike that landed in the
    # seconds of fighting) come between them as the referee's commands from the judge.
    commands = [c.split()[1] for c in figures["referee_commands"]]
    assert [c for c in commands if not c.startswith("point_")] == ["hajime", "quit"], commands
    valid = sum(s["result"] == "valid_hit" for s in figures["strike_details"])
    assert commands.count("point_us") <= valid and "point_them" not in commands, figures
    assert figures["referee_mode"] == "ended" and figures["servo_mode"] == "free"
    assert os.waitstatus_to_exitcode(status) == 0
