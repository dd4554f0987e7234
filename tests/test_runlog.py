"""Run logs: a bout writes one MCAP file, it reads back, replays, survives a kill and a cut."""

import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.app import run as app_run
from shunjun_drake.app.bout import BoutOptions
from shunjun_drake.app.collect import collect_samples
from shunjun_drake.app.replay import replay
from shunjun_drake.calibration.system import ArmTarget
from shunjun_drake.camera.frames import CameraFrame, Intrinsics, organized_cloud
from shunjun_drake.cli import main
from shunjun_drake.errors import ConfigError
from shunjun_drake.ics.emulator import IcsEmulator
from shunjun_drake.perception import DetectorConfig
from shunjun_drake.rules import TECHNIQUE_TARGET, MatchRules
from shunjun_drake.runlog import RunLog, add_run_logger, log_port, open_run_log, read_log, write
from shunjun_drake.runlog.images import decode_frame, measured_z
from shunjun_drake.runlog.summary import summarize
from shunjun_drake.runlog.topics import FRAME_TOPICS, SCHEMAS, foxglove_layout, frame_messages
from shunjun_drake.station.scenario import load_scenario
from shunjun_drake.strategy import SelectorConfig, StrikeSelector
from tests.test_bout import fight

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bout_log(tmp_path_factory):
    """A one-strike closed-loop bout in simulation, logged."""
    path = tmp_path_factory.mktemp("bout") / "bout.mcap"
    with open_run_log(path, command="test"):
        result, _ = fight(["men"])
    return path, result


def test_a_bout_writes_one_readable_log(bout_log):
    path, result = bout_log
    data = read_log(path)
    assert data.end.complete and data.end.bytes_read == data.end.file_bytes
    counts = data.counts()
    strike = result.strikes[0]
    # The look (a segment of its own clock, one frame) and then the bout.
    look, bout = data.segments()
    assert look.setup["source"] == "look" and bout.setup["kind"] == "bout"
    assert bout.offset_s >= 1.0 and len(look.frames()) == 1
    duration = data.end.last_time_s - bout.offset_s
    # Every camera frame of the bout (5 Hz from t = 0) in all four images, the same times.
    frames = bout.frames()
    times = np.array([f.time_s for f in frames])
    assert times[0] == 0.0 and np.allclose(np.diff(times), 0.2, atol=1e-6)
    assert len(frames) >= int(duration * 5) - 1
    assert {counts[t] for t in FRAME_TOPICS if t != "/camera/cloud"} == {len(frames) + 1}
    assert "/camera/cloud" not in counts       # the depth rebuilds every cloud exactly
    assert frames[0].point_cloud_C.shape == (240, 320, 6)
    assert np.isfinite(frames[-1].point_cloud_C[..., 2]).sum() > 1000
    # The decision: the one strike, chosen at 0.3 s among the allowed techniques seen.
    (decision,) = [m.data for m in data.topic("/strategy/decision")]
    assert decision["technique"] == strike.technique == "men"
    assert decision["time_s"] == pytest.approx(strike.start_s, abs=1e-12)
    assert decision["allowed"] == ["men"] and "men" in decision["seen"]
    assert decision["rule"] == "uniform" and decision["why"] == "random among allowed and seen: ['men']"
    assert decision["target_A"] == pytest.approx(strike.target_A, abs=1e-12)
    # ... and the detection it came from, in C and in A with covariances.
    at = [m.data for m in bout.topic("/perception/detections") if abs(m.t - strike.start_s) < 1e-6]
    men = [t for t in at[0]["targets_A"] if t["kind"] == "men"][0]
    assert men["position_A"] == pytest.approx(strike.target_A, abs=1e-12)
    cov = np.array(men["covariance_A"])
    assert cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(cov) > 0)
    assert {t["kind"] for t in at[0]["targets_C"]} == {"men", "kote", "do"}
    # The plan: trajectory samples and the contact time the bout reports.
    (plan,) = [m.data for m in data.topic("/planning/plan")]
    assert plan["ok"] and plan["technique"] == "men"
    assert plan["start_time_s"] + plan["contact_time_s"] == pytest.approx(strike.contact_time_s)
    q = np.array(plan["trajectory"]["q_rad"])
    assert q.shape[1] == 5 and len(q) == len(plan["trajectory"]["time_s"]) > 10
    # The judgement, the calibration in use, the camera's pose, servo traffic at 50 Hz.
    (judgement,) = [m.data for m in data.topic("/match/judgement")]
    assert judgement["result"] == strike.outcome.result == "valid_hit"
    assert data.first("/calibration")["translation_m"] == pytest.approx(
        bout.setup["calibration"]["translation_m"])
    assert counts["/tf"] == 2                                 # the look's and the bout's
    assert counts["/servo/state"] == pytest.approx(duration / 0.02, abs=2)
    status = data.topic("/servo/status")[-1].data
    assert status["mode"] == "running" and len(status["health"]) == 5


def test_replay_reproduces_every_detection_and_decision(bout_log):
    path, _ = bout_log
    result = replay(path)
    assert result.rate == 1.0, result.mismatches
    assert result.detections >= 5 and result.decisions == 1
    assert result.max_error_m == 0.0           # the frames come back bit for bit
    assert result.log_complete


def test_replay_with_another_detector_config_is_not_reproduced(bout_log, tmp_path, capsys):
    """The check can fail: fitting on fewer points moves the targets by more than 0.1 mm."""
    path, _ = bout_log
    result = replay(path, detector_config=DetectorConfig(max_fit_points=40))
    assert result.rate < 1.0 and result.mismatches
    assert result.max_error_m > 1e-4
    cfg = tmp_path / "detector.yaml"
    cfg.write_text("max_fit_points: 40\n")
    assert main(["replay", str(path), "--detector", str(cfg)]) == 1
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["replay_reproduced_rate"] < 1.0
    assert main(["replay", str(path)]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["replay_reproduced_rate"] == 1.0


def test_a_log_cut_short_reads_and_replays_up_to_where_it_ends(bout_log, tmp_path, capsys):
    path, _ = bout_log
    whole = read_log(path)
    blob = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(blob[:int(len(blob) * 0.6)])
    data = read_log(cut)
    assert not data.end.complete and data.end.reason
    assert 0 < data.end.bytes_read < data.end.file_bytes
    assert 0 < len(data.messages) < len(whole.messages)
    assert data.end.last_time_s < whole.end.last_time_s
    # What is there is the log's prefix, message for message.
    for a, b in zip(data.topic("/perception/detections"), whole.topic("/perception/detections")):
        assert a.t == b.t and a.data == b.data
    result = replay(cut)
    assert result.rate == 1.0, result.mismatches
    assert 0 < result.detections < replay(path).detections
    assert main(["replay", str(cut)]) == 0
    out = capsys.readouterr().out
    assert "cut short" in out and f"t = {data.end.last_time_s:.3f} s" in out
    # Cut inside the header: not a log at all.
    stub = tmp_path / "stub.mcap"
    stub.write_bytes(blob[:5])
    with pytest.raises(ConfigError, match="not an MCAP"):
        read_log(stub)


def test_log_summary_prints_a_table_and_one_json_line(bout_log, capsys):
    path, result = bout_log
    assert main(["log", "summary", str(path)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(lines[-1])
    assert figures == json.loads(json.dumps(summarize(read_log(path))))
    assert figures["frames"] == read_log(path).counts()["/camera/depth"]
    assert figures["decisions_per_technique"] == {"men": 1}
    assert figures["outcomes"] == {"valid_hit": 1} and figures["strikes"] == 1
    assert set(figures["detections_per_kind"]) == {"men", "kote", "do"}
    assert figures["bus"]["mode"] == "running" and figures["errors"] == 0
    assert figures["log_mb_per_minute"] > 0
    assert any(line.strip().startswith("strikes") and "valid_hit 1" in line for line in lines)
    # the decision names the frame it was chosen from: the newest one at that look (5 Hz)
    decision = read_log(path).topic("/strategy/decision")[-1].data
    assert 0.0 <= decision["time_s"] - decision["frame_time_s"] < 0.2 + 1e-9, decision
    # the simulated station logs no servo commands per strike: no figure
    assert figures["frame_to_command_ms"] == {"count": 0, "median": None, "max": None,
                                              "wall_median": None, "wall_max": None}


def test_log_summary_times_frame_to_command_from_the_decisions_and_first_commands(tmp_path):
    """Per strike: its first servo command's time less its decision's frame time stamp."""
    path = tmp_path / "f2c.mcap"
    with open_run_log(path, command="test") as runlog:
        for rid, frame_s, chosen_s, first_s in ((1, 0.9, 1.0, 1.05), (2, 2.9, 3.0, 3.13),
                                                (3, 4.9, 5.0, 4.97), (4, None, 7.0, 7.2)):
            runlog.write("/strategy/decision", chosen_s, {
                "request_id": rid, "technique": "men", "frame_time_s": frame_s,
                "frame_wall_unix_s": None if frame_s is None else 1e9 + frame_s})
            if rid != 3:   # strike 3 was never commanded
                runlog.write("/servo/first_command", first_s, {
                    "request_id": rid, "technique": "men", "time_s": first_s,
                    "plan_start_s": first_s - 0.01, "commanded_rad": [0.0] * 5,
                    "wall_unix_s": 1e9 + first_s + 0.01 * rid})   # the run fell behind
    f2c = summarize(read_log(path))["frame_to_command_ms"]
    assert f2c == {"count": 2, "median": 190.0, "max": 230.0, "wall_median": 205.0,
                   "wall_max": 250.0}


def test_other_parts_add_topics_with_one_call_and_errors_land_in_the_log(tmp_path):
    write("/match/call", 0.0, {"technique": "men"})          # no log open: nothing happens
    path = tmp_path / "calls.mcap"
    with open_run_log(path, command="test") as runlog:
        write("/match/call", 0.5, {"technique": "men", "spoken_at_s": 0.5, "nan": math.nan})
        runlog.new_segment("second")
        write("/match/call", 0.25, {"technique": "kote"})
        logging.getLogger("shunjun_drake.test").error("the camera stopped")
    data = read_log(path)
    calls = data.topic("/match/call")
    assert [c.data["technique"] for c in calls] == ["men", "kote"]
    assert calls[0].data["nan"] is None                       # JSON has no NaN
    assert calls[1].t == pytest.approx(2.25)                  # after the first segment, whole s
    (err,) = data.topic("/log")
    assert err.data.message == "the camera stopped" and err.data.level == 4
    assert summarize(data)["errors"] == 1
    with pytest.raises(ConfigError, match="exists"):
        RunLog(path)
    with pytest.raises(ConfigError, match=".mcap"):
        RunLog(tmp_path / "x.log")


def test_frames_are_logged_so_their_cloud_comes_back_bit_for_bit(rng):
    """The depth logged is the measured z that rebuilds the cloud exactly; a cloud that is
    not pinhole back-projection is logged whole, and comes back exactly too."""
    intr = Intrinsics.from_fov_x(320, 240, 74.0)
    scale = (1.0, 1.005, 1.0018)
    z_meas = rng.uniform(0.3, 1.2, (240, 320)).astype(np.float32)
    valid = rng.random((240, 320)) > 0.3
    creg = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
    cloud = organized_cloud(z_meas, creg, valid, intr, scale)
    z = measured_z(cloud, intr, scale)
    again = organized_cloud(z, creg, np.isfinite(z), intr, scale)
    assert np.array_equal(again, cloud, equal_nan=True)
    bent = cloud.copy()
    bent[..., 0] += 1e-3                       # not what a pinhole camera makes
    assert measured_z(bent, intr, scale) is None
    for c, whole in ((cloud, False), (bent, True)):
        frame = CameraFrame(0.4, np.zeros((480, 640, 3), np.uint8), creg,
                            c[..., 2].copy(), valid.astype(np.float32), c)
        msgs = dict(frame_messages(frame, depth=intr, scale=scale))
        assert ("/camera/cloud" in msgs) == whole
        back = decode_frame(0.4, msgs, intr, Intrinsics.from_fov_x(640, 480, 74.0), scale)
        has = np.isfinite(c[..., 2])             # the colour of the points there are
        assert np.array_equal(back.point_cloud_C[..., :3], c[..., :3], equal_nan=True)
        assert np.array_equal(back.point_cloud_C[has], c[has])
        assert np.array_equal(back.color_registered[has], creg[has])
        assert not back.color_registered[~has].any()


def test_the_foxglove_layout_shows_logged_topics():
    layout = json.loads(foxglove_layout().read_text())
    shown = set()
    for config in layout["configById"].values():
        shown |= set(config.get("topics", {}))
        for key in ("topicPath",):
            if key in config:
                shown.add(config[key].split(".")[0])
        if "imageMode" in config:
            shown.add(config["imageMode"]["imageTopic"])
        shown |= {p["value"].split(".")[0] for p in config.get("paths", [])}
    known = set(SCHEMAS) | set(FRAME_TOPICS) | {"/tf", "/perception/scene", "/log"}
    assert shown and shown <= known, shown - known


_CHILD = """
import sys
from shunjun_drake.app.bout import BoutOptions, make_bout, play_bout
from shunjun_drake.app.match import CalibrationStep, camera_pose_from, fit_opponent, look
from shunjun_drake.calibration import apply_calibration
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.robot import resolve_robot
from shunjun_drake.runlog import open_run_log
from shunjun_drake.station.scenario import load_scenario
from tests.test_bout import true_calibration

scenario = load_scenario("diagrams/sim_camera.yaml")
cal = true_calibration(scenario.robot)
robot = apply_calibration(resolve_robot(scenario.robot), cal)
seen = look(scenario, CalibrationStep(cal, robot, 0, 0, 0, 0, 0, 0, None))
model = PlanningModel(robot, opponent=fit_opponent(seen.targets_A),
                      camera_pose=camera_pose_from(cal))
options = BoutOptions(duration_s=60.0, each_technique=0)   # far longer than the test waits
with open_run_log(sys.argv[1], command="test", flush_period_s=0.2):
    play_bout(make_bout(scenario, cal, robot, model, options=options), options)
"""


def _kill_when(path: Path, code: str, ready, timeout_s: float = 120.0):
    """Run `code` (argv[1] = path) in a child, SIGKILL it once ready(read_log(path))."""
    child = subprocess.Popen([sys.executable, "-c", code, str(path)], cwd=REPO,
                             env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and child.poll() is None:
            if path.exists() and path.stat().st_size > 0 and ready(read_log(path)):
                break
            time.sleep(0.1)
        assert child.poll() is None, "the child ended before it was killed"
        os.kill(child.pid, signal.SIGKILL)
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
    return read_log(path)


_WRITER = """
import sys, time
import numpy as np
from shunjun_drake.camera.frames import CameraFrame
from shunjun_drake.runlog import RunLog
from shunjun_drake.runlog.topics import frame_messages
log = RunLog(sys.argv[1], command="test", flush_period_s=0.1)
rng = np.random.default_rng(0)
for k in range(100000):
    log.write("/counter", 0.01 * k, {"k": k})
    if k % 10 == 0:
        cloud = rng.uniform(0.3, 1.2, (240, 320, 6)).astype(np.float32)
        frame = CameraFrame(0.01 * k, np.zeros((480, 640, 3), np.uint8),
                            np.full((240, 320, 3), k % 256, np.uint8), cloud[..., 2],
                            np.ones((240, 320), np.float32), cloud)
        for topic, msg in frame_messages(frame):
            log.write(topic, frame.time_s, msg)
    time.sleep(0.005)
"""


def test_a_killed_writer_leaves_every_flushed_chunk(tmp_path):
    """SIGKILL while writing: the file reads as a prefix of what was written, nothing
    missing before its end and the frames whole (the writer flushes every 0.1 s)."""
    data = _kill_when(tmp_path / "killed.mcap", _WRITER,
                      lambda d: len(d.topic("/counter")) >= 60, timeout_s=60)
    assert not data.end.complete and data.end.bytes_read <= data.end.file_bytes
    ks = [m.data["k"] for m in data.topic("/counter")]
    assert len(ks) >= 60 and ks == list(range(len(ks)))
    depth = data.topic("/camera/depth")
    assert len(ks[::10]) - 1 <= len(depth) <= len(ks[::10])   # the newest may be cut off
    assert depth[-1].data.width == 320 and len(depth[-1].data.data) == 320 * 240 * 4


@pytest.mark.slow
def test_a_killed_bout_leaves_a_readable_prefix_that_replays(tmp_path):
    """SIGKILL mid-bout: the file holds every chunk flushed before, and it replays."""
    data = _kill_when(tmp_path / "killed.mcap", _CHILD,
                      lambda d: len(d.topic("/strategy/decision")) >= 2)
    path = data.path
    assert not data.end.complete
    assert len(data.topic("/strategy/decision")) >= 2
    assert len(data.topic("/camera/depth")) >= 5
    assert all(TECHNIQUE_TARGET[d.data["technique"]] in d.data["seen"]
               for d in data.topic("/strategy/decision"))
    result = replay(path)
    assert result.rate == 1.0, result.mismatches
    assert not result.log_complete and "cut short" in result.log_end


def test_bout_options_are_in_the_setup(bout_log):
    setup = read_log(bout_log[0]).segments("bout")[0].setup
    assert setup["kind"] == "bout"
    assert setup["selector"]["period_s"] == BoutOptions().selector_period_s
    assert setup["camera"]["depth"]["width"] == 320 and setup["camera"]["rate_hz"] == 5.0


@pytest.fixture
def emulator(stepped_clock, monkeypatch):
    """The ICS emulator, its servos moving in the run's simulation time (as in test_run)."""
    def simulator(diagram):
        sim = Simulator(diagram)
        stepped_clock.follow(sim)
        return sim
    monkeypatch.setattr(app_run, "Simulator", simulator)
    with IcsEmulator(clock=stepped_clock) as e:
        yield e


def test_shunjun_run_logs_servo_traffic_and_bus_health(emulator, tmp_path, capsys):
    path = tmp_path / "run.mcap"
    assert main(["run", "--port", emulator.port, "--motion", "home", "--hold", "0.2",
                 "--log", str(path)]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    data = read_log(path)
    assert data.end.complete and data.first("/run/info")["command"] == "run"
    (segment,) = data.segments("station")
    assert segment.setup["motion"] == "home"
    states = data.topic("/servo/state")
    assert len(states) >= 0.8 * figures["duration_s"] / 0.02       # the servo period (ICS)
    last = data.topic("/servo/status")[-1].data
    assert last["backend"] == "ics" and last["mode"] == "running"
    assert last["transactions"] > 0 and last["failures"] == 0
    # Logged when it changes and once a second: at most the run's final counts.
    assert 0 < min(h["transactions"] for h in last["health"])
    assert all(h["transactions"] <= n for h, n in zip(last["health"], figures["transactions"]))
    assert main(["run", "--port", emulator.port, "--motion", "home", "--hold", "0.2",
                 "--log", str(path)]) == 2
    assert "--force" in capsys.readouterr().err           # a log is not replaced silently


def test_collection_logs_each_marker_frame_and_replays_it(tmp_path):
    """Step by step (calibration collection): each pose's frame and its marker detection,
    replayed through detect_targets with what the log recorded."""
    scenario = load_scenario("diagrams/sim_camera.yaml")
    path = tmp_path / "collect.mcap"
    with open_run_log(path, command="calibrate collect"):
        samples = collect_samples("sim_camera", str(tmp_path / "s.jsonl"), n=2,
                                  scenario=scenario)
    data = read_log(path)
    (segment,) = data.segments()
    assert segment.setup["source"] == "collect"
    detections = segment.topic("/perception/detections")
    assert len(detections) == 2 and len(segment.frames()) == 2
    for d, s in zip(detections, samples):
        (marker,) = [t for t in d.data["targets_C"] if t["kind"] == "marker"]
        assert marker["position_C"] == pytest.approx(s.marker_C, abs=1e-12)
    result = replay(path)
    assert result.rate == 1.0 and result.detections == 2 and result.decisions == 0
    fewer = _config(tmp_path, "kinds: [men]\n")              # no marker any more
    assert main(["replay", str(path), "--detector", str(fewer)]) == 1


def _config(tmp_path, text):
    path = tmp_path / "detector.yaml"
    path.write_text(text)
    return path


@pytest.mark.slow
def test_the_demo_logs_every_step_and_replays(tmp_path, capsys):
    """`shunjun demo` (open loop): collection, the look, the planned match and its play,
    each a segment of the one log; the frames' detections replay exactly."""
    path = tmp_path / "demo.mcap"
    assert main(["demo", "--poses", "12", "--techniques", "men", "--out", str(tmp_path / "w"),
                 "--log", str(path)]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    data = read_log(path)
    assert [s.setup.get("source", s.setup["kind"]) for s in data.segments()] == [
        "collect", "look", "match"]
    summary = summarize(data)
    assert summary["frames"] >= figures["calibration_samples"] + 1   # + poses gated out
    assert summary["decisions_per_technique"] == {"men": 1} and summary["plans_ok"] == 1
    assert summary["outcomes"] == {"valid_hit": 1}
    match = data.segments("match")[0]
    assert len(match.topic("/servo/state")) > 50             # the match played on the servos
    assert data.first("/calibration")["robot_name"]
    result = replay(path)
    assert result.rate == 1.0 and result.detections == summary["detection_messages"]


def test_any_port_is_logged_with_one_call(tmp_path):
    """log_port: a vector port every period, an abstract one when it changes."""
    builder = DiagramBuilder()
    clock = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(
        [0.0, 1.0], np.array([[0.0, 1.0], [0.0, 2.0]]))))          # (t, 2 t)
    status = builder.AddSystem(ConstantValueSource(AbstractValue.Make({"camera": "streaming"})))
    assert log_port(builder, clock.get_output_port(), "/test/clock") is None    # no log open
    path = tmp_path / "ports.mcap"
    with open_run_log(path, command="test"):
        log_port(builder, clock.get_output_port(), "/test/clock", period_s=0.1, on_change=False)
        log_port(builder, status.get_output_port(), "/camera/status", period_s=0.1)
        simulator = Simulator(builder.Build())
        simulator.AdvanceTo(0.45)
    data = read_log(path)
    ticks = data.topic("/test/clock")
    assert [round(m.t, 6) for m in ticks] == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert ticks[2].data == pytest.approx([0.2, 0.4])
    assert [m.data for m in data.topic("/camera/status")] == [{"camera": "streaming"}]


@pytest.mark.parametrize("choice", ["most_likely", "uniform"])
def test_the_decision_says_which_rule_chose_and_the_candidates_odds(tmp_path, choice):
    """/strategy/decision names the selector's rule; for most_likely it carries every
    candidate's probability and the choice is the likeliest."""
    odds = {"men": 0.4, "kote": 0.9, "do": 0.7}
    seen = [ArmTarget(kind, np.array([0.3, 0.0, 0.1 * i]), 1e-6 * np.eye(3))
            for i, kind in enumerate(odds)]
    rules = MatchRules(techniques=["men", "kote", "do"])
    builder = DiagramBuilder()
    selector = builder.AddSystem(StrikeSelector(
        rules, config=SelectorConfig(choice), period_s=0.1,
        likelihood=(lambda t, _: odds[t]) if choice == "most_likely" else None))
    targets = builder.AddSystem(ConstantValueSource(AbstractValue.Make(seen)))
    idle = builder.AddSystem(ConstantVectorSource([0.0]))
    builder.Connect(targets.get_output_port(), selector.GetInputPort("targets_A"))
    builder.Connect(idle.get_output_port(), selector.GetInputPort("busy"))
    path = tmp_path / "decisions.mcap"
    with open_run_log(path, command="test") as runlog:
        add_run_logger(builder, runlog, {
            "targets_A": targets.get_output_port(), "busy": idle.get_output_port(),
            **{name: selector.GetOutputPort(name) for name in ("request", "history", "choice")}},
            rules=rules, look_period_s=0.1, servo_period_s=0.0)
        Simulator(builder.Build()).AdvanceTo(0.65)
    decisions = [m.data for m in read_log(path).topic("/strategy/decision")]
    assert len(decisions) >= 2 and all(d["rule"] == choice for d in decisions)
    first, second = decisions[:2]
    if choice == "most_likely":
        assert first["probabilities"] == odds and first["technique"] == "kote"
        assert first["why"] == ("most likely to land among allowed and seen: "
                                "men 0.400, kote 0.900, do 0.700")
        # kote may not repeat within 3 s: the likeliest of the other two
        assert second["probabilities"] == {"men": 0.4, "do": 0.7} and second["technique"] == "do"
    else:
        assert first["probabilities"] == {} and first["why"].startswith("random among")
