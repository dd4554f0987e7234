"""`shunjun sweep`: Monte-Carlo bouts on a process pool or Ray, results as they come, resume."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import shunjun_drake.app.sweep as sweep_module
import shunjun_drake.cli as cli
from shunjun_drake.app.sweep import (
    SweepOptions,
    available_opponents,
    draw_placements,
    opponent_scenario,
    read_results,
    run_sweep,
)
from shunjun_drake.app.sweep_report import plot_hit_rates, summarize, table, unstruck_targets
from shunjun_drake.calibration import save_calibration
from shunjun_drake.errors import ConfigError
from shunjun_drake.scene.opponent import OpponentPlacement
from shunjun_drake.station.scenario import load_scenario
from tests.test_bout import true_calibration

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def calibration_file(tmp_path):
    """The simulation's truth as the sweep's calibration (no self-calibration: fast)."""
    return str(save_calibration(true_calibration("nominal"), tmp_path / "true.calibration.yaml"))


def lines_of(path):
    return [json.loads(t) for t in Path(path).read_text().splitlines()]


def fake_runner(calls):
    """A runner that records the jobs it is given and answers each with a result line
    (the file, resume and report logic is under test here, not the bouts)."""
    def run(jobs, workers):
        for job in jobs:
            calls.append(job.key)
            yield {"key": job.key, "opponent": job.opponent, "placement": job.placement,
                   "seed": job.seed, "stance": job.stance, "error": None,
                   "targets_seen": ["men"], "targets_missed": [],
                   "never_hit": [] if job.placement == 0 else ["men"],
                   "strikes": [{"technique": "men", "planned": True,
                                "result": "valid_hit" if job.placement == 0 else "miss",
                                "start_s": 0.3, "detail": ""}], "wall_s": 1.0}
    return run


def test_results_are_written_as_they_come_and_resume_skips_the_done(tmp_path, calibration_file):
    scenario = load_scenario("diagrams/sim_camera.yaml")
    options = SweepOptions(placements=2, seeds=[0, 1], techniques=["men"])
    out = tmp_path / "s.jsonl"
    calls = []
    run = run_sweep(scenario, options, out, runner=fake_runner(calls),
                    calibration_file=calibration_file)
    assert run.ran == 4 and run.skipped == 0 and len(calls) == 4
    header, done = read_results(out)
    assert header == options.header() and sorted(done) == sorted(calls)
    # A sweep killed mid-line: the torn line and the bouts after it are fought again.
    text = out.read_text().splitlines(keepends=True)
    out.write_text("".join(text[:3]) + text[3][:40])
    calls.clear()
    run = run_sweep(scenario, options, out, runner=fake_runner(calls), resume=True,
                    calibration_file=calibration_file)
    assert run.skipped == 2 and run.ran == 2 and len(calls) == 2
    assert set(calls).isdisjoint(json.loads(t)["key"] for t in text[1:3])
    assert len(lines_of(out)) == 5 and len(run.lines) == 4        # header + 4 bouts, no tear
    figures = summarize(run.lines, ["men"], wall_s=60.0, ran=run.ran, workers=0)
    assert figures["hit_rate"] == 0.5 and figures["by_placement"] == {"0": 1.0, "1": 0.0}
    assert figures["bouts_per_minute"] == 2.0 and figures["bouts_every_technique_hit"] == 2
    assert figures["bouts_every_target_hit"] == 2 and figures["unstruck_targets"] == {"men": 2}
    # A target counts as struck by any technique at it (a tsuki strikes the men), not
    # by a hit elsewhere; one the camera did not see is not counted.
    line = {"targets_seen": ["do", "men"], "strikes": [
        {"technique": "tsuki", "result": "valid_hit"}, {"technique": "kote", "result": "valid_hit"},
        {"technique": "do", "result": "wrong_part"}]}
    assert unstruck_targets(line) == ["do"]
    assert unstruck_targets({**line, "targets_seen": ["men"]}) == []
    assert "men" in table(run.lines, ["men"])
    png = plot_hit_rates(run.lines, ["men"], tmp_path / "s.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # Another sweep's file is not resumed.
    with pytest.raises(ConfigError, match="placements"):
        run_sweep(scenario, SweepOptions(placements=3, seeds=[0, 1], techniques=["men"]), out,
                  runner=fake_runner([]), resume=True, calibration_file=calibration_file)


def test_the_opponent_axis_enters_the_scenario_in_one_place():
    scenario = load_scenario("diagrams/sim_camera.yaml")
    stance = OpponentPlacement(0.52, 0.01, 0.0, 5.0)
    assert 0 in available_opponents() and 49 in available_opponents()
    assert opponent_scenario(scenario, 0, stance).opponent == stance
    # a family member: the same stance, that member's robot (its own target sizes)
    member = opponent_scenario(scenario, 3, stance).opponent
    assert member.member == 3 and member.distance_m == stance.distance_m
    with pytest.raises(ConfigError, match="opponent -1"):
        opponent_scenario(scenario, -1, stance)
    with pytest.raises(ConfigError, match="opponents"):
        SweepOptions(opponents=[0, -3]).validate()
    with pytest.raises(ConfigError, match="opponents"):
        SweepOptions(opponents=[0, 0]).validate()
    a, b = draw_placements(SweepOptions(placements=20)), draw_placements(SweepOptions(placements=20))
    assert a == b and len({p.yaw_deg for p in a}) == 20
    assert all(abs(p.distance_m - 0.5) <= 0.05 and abs(p.yaw_deg) <= 15 for p in a)


def test_each_member_can_stand_at_placements_of_its_own(tmp_path, monkeypatch):
    """--placement-per-member: each member's placements are drawn from the seed and the
    member (the same whichever members the sweep fights); without it every member
    stands at the one shared set."""
    scenario, cal = load_scenario("sim_camera"), true_calibration("nominal")
    options = SweepOptions(opponents=[0, 4, 9], placements=2, placement_seed=1,
                           placement_per_member=True)
    jobs = sweep_module.make_jobs(options, scenario, cal)
    stances = {(j.opponent, j.placement): j.stance for j in jobs}
    assert len(jobs) == 6 and len({(s["distance_m"], s["yaw_deg"]) for s in stances.values()}) == 6
    assert all(abs(s["distance_m"] - 0.5) <= 0.05 and abs(s["lateral_m"]) <= 0.05
               and abs(s["yaw_deg"]) <= 15 for s in stances.values())
    alone = sweep_module.make_jobs(SweepOptions(opponents=[9], placements=2, placement_seed=1,
                                                placement_per_member=True), scenario, cal)
    assert [j.stance for j in alone] == [stances[(9, 0)], stances[(9, 1)]]
    shared = sweep_module.make_jobs(SweepOptions(opponents=[0, 4, 9], placements=2,
                                                 placement_seed=1), scenario, cal)
    assert {j.opponent: j.stance for j in shared if j.placement == 0}[4] == \
        {j.opponent: j.stance for j in shared if j.placement == 0}[9]
    assert "placement_per_member" in options.header() and options.header() != \
        SweepOptions(opponents=[0, 4, 9], placements=2, placement_seed=1).header()
    # The command line's flag sets it.
    seen = {}

    def fake_run(scenario, options, out, **kw):
        seen["options"] = options
        raise ConfigError("stop here")
    monkeypatch.setattr("shunjun_drake.cli.sweep.run_sweep", fake_run)
    cli.main(["sweep", "--placement-per-member", "--out", str(tmp_path / "s.jsonl")])
    assert seen["options"].placement_per_member


@pytest.mark.parametrize("argv, message", [
    (["--workers", "-1"], "--workers"),
    (["--placements", "0"], "--placements"),
    (["--opponents", "0,-7"], "--opponents"),
    (["--techniques", "men,men"], "--techniques"),
    (["--seeds", "3-1"], "--seeds"),
    (["--resume", "--force"], "contradict"),
    (["--resume"], "does not exist"),
])
def test_bad_options_are_refused_before_any_bout(tmp_path, capsys, monkeypatch, argv, message):
    out = tmp_path / "s.jsonl"
    if "--force" in argv:
        out.write_text("{}\n")

    def no_bouts(*a, **k):                # the bouts' jobs are made first: none may be
        raise AssertionError("the sweep made its bouts before refusing")
    monkeypatch.setattr(sweep_module, "make_jobs", no_bouts)
    code = cli.main(["sweep", "--out", str(out), *argv])
    assert code in (1, 2) and message in capsys.readouterr().err
    assert not out.with_suffix(".png").exists()


def test_an_existing_sweep_is_not_overwritten_without_force(tmp_path, capsys):
    out = tmp_path / "s.jsonl"
    out.write_text("a user's sweep\n")
    assert cli.main(["sweep", "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err and out.read_text() == "a user's sweep\n"


def _sweep_cmd(out, calibration_file, *extra):
    return [sys.executable, "-m", "shunjun_drake.cli", "sweep", "--placements", "2",
            "--techniques", "men", "--calibration", calibration_file, "--out", str(out), *extra]


def _env():
    return dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))


@pytest.mark.slow
def test_a_sweep_on_two_workers_writes_a_line_per_bout_and_a_plot(tmp_path, calibration_file):
    out = tmp_path / "s.jsonl"
    run = subprocess.run(_sweep_cmd(out, calibration_file, "--workers", "2"), capture_output=True,
                         text=True, env=_env(), timeout=600)
    assert run.returncode == 0, run.stderr
    bouts = lines_of(out)[1:]
    assert sorted(b["key"] for b in bouts) == ["o0-p0-s0", "o0-p1-s0"]
    assert all(b["error"] is None and b["strikes"] for b in bouts)
    figures = json.loads(run.stdout.strip().splitlines()[-1])
    assert figures["bouts"] == 2 and figures["workers"] == 2 and figures["strikes_asked"] >= 2
    assert out.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_a_killed_sweep_resumes_without_fighting_its_bouts_again(tmp_path, calibration_file):
    out = tmp_path / "s.jsonl"
    proc = subprocess.Popen(_sweep_cmd(out, calibration_file, "--workers", "0"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env())
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            if out.exists() and len(out.read_text().splitlines()) >= 2:
                break
            time.sleep(0.2)
        assert proc.poll() is None, "the sweep ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    first = lines_of(out)[1]
    run = subprocess.run(_sweep_cmd(out, calibration_file, "--workers", "0", "--resume"),
                         capture_output=True, text=True, env=_env(), timeout=600)
    assert run.returncode == 0, run.stderr
    bouts = lines_of(out)[1:]
    assert [b["key"] for b in bouts].count(first["key"]) == 1 and len(bouts) == 2
    assert bouts[0] == first                                # kept as it was, not fought again
    figures = json.loads(run.stdout.strip().splitlines()[-1])
    assert figures["resumed"] == 1 and figures["bouts_run"] == 1 and figures["bouts"] == 2


@pytest.mark.slow
def test_a_sweep_on_a_local_ray(tmp_path, calibration_file):
    pytest.importorskip("ray")
    from shunjun_drake.app.sweep_ray import ray_runner
    out = tmp_path / "s.jsonl"
    run = run_sweep(load_scenario("diagrams/sim_camera.yaml"),
                    SweepOptions(placements=2, techniques=["men"]), out, workers=2,
                    runner=ray_runner("local"), calibration_file=calibration_file)
    assert run.ran == 2 and len(lines_of(out)) == 3
    assert all(line["error"] is None and line["strikes"] for line in run.lines), run.lines


@pytest.mark.slow
def test_each_technique_strikes_every_technique_the_asked_number_of_times(tmp_path,
                                                                         calibration_file):
    """`--each-technique 2`: the bout goes on until men and kote have each been struck
    (planned, not aborted) twice, and ends with the strike that completed the set."""
    out = tmp_path / "s.jsonl"
    code = cli.main(["sweep", "--placements", "1", "--techniques", "men,kote",
                     "--each-technique", "2", "--workers", "0",
                     "--calibration", calibration_file, "--out", str(out)])
    assert code == 0
    (bout,) = lines_of(out)[1:]
    assert bout["error"] is None
    made = [s["technique"] for s in bout["strikes"]
            if s["planned"] and s["result"] != "aborted"]
    counts = {k: made.count(k) for k in ("men", "kote")}
    assert min(counts.values()) >= 2, bout["strikes"]
    # It stopped at once: before the last strike made, one technique was still short of 2.
    before = made[:-1]
    assert min(before.count(k) for k in ("men", "kote")) < 2, bout["strikes"]
    assert lines_of(out)[0]["each_technique"] == 2
