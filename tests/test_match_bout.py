"""A legal match in the simulated closed-loop bout: every strike called first, a scripted referee.

One bout (module fixture): はじめ, a 待て in the middle of the first swing, a
second 待て, はじめ, fight, 止め. The figures are read from the command the
servos were sent (a VectorLogSink on the referee's output), the calls, and the
hit monitor's contacts; the arm's own motion from the plant (a Recorder on the
station's plant_state, added through make_bout's observe hook).
"""

import math
import wave

import numpy as np
import pytest
from pydrake.systems.framework import EventStatus, LeafSystem

from shunjun_drake.app.bout import BoutOptions, make_bout, play_bout
from shunjun_drake.app.match import CalibrationStep, camera_pose_from, fit_opponent, look
from shunjun_drake.calibration import apply_calibration
from shunjun_drake.match.announcer import Announcer
from shunjun_drake.match.calls import CallConfig, CallTrack, render_clips
from shunjun_drake.match.commands import RefereeScript, ScriptEvent, ScriptSource
from shunjun_drake.match.figures import StrikeEvent, call_figures, halt_figures, judge
from shunjun_drake.match.referee import RefereeSystem
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.robot import CHUDAN_RAD, resolve_robot
from shunjun_drake.rules import MatchRules
from shunjun_drake.station.scenario import load_scenario
from tests.test_bout import true_calibration

SCRIPT = [(0.2, "hajime"), (0.55, "mate"), (0.6, "mate"), (1.4, "hajime"), (3.6, "yame")]


class Recorder(LeafSystem):
    """Keeps (time, plant_state) every 5 ms in `rows` (the bout's simulator is play_bout's)."""

    def __init__(self):
        super().__init__()
        self.rows = []
        self.DeclareVectorInputPort("plant_state", 10)
        self.DeclarePeriodicPublishEvent(0.005, 0.0, self._keep)

    def _keep(self, context):
        self.rows.append((context.get_time(), self.get_input_port().Eval(context).copy()))
        return EventStatus.Succeeded()

    def motion(self):
        """times, q (N, 5), v (N, 5) of the plant [true rad]."""
        t = np.array([r[0] for r in self.rows])
        x = np.array([r[1] for r in self.rows])
        return t, x[:, :5], x[:, 5:]


def refereed_bout(script, duration_s):
    scenario = load_scenario("diagrams/sim_camera.yaml")
    cal = true_calibration(scenario.robot)
    robot = apply_calibration(resolve_robot(scenario.robot), cal)
    seen = look(scenario, CalibrationStep(cal, robot, 0, 0, 0, 0, 0, 0, None))
    model = PlanningModel(robot, opponent=fit_opponent(seen.targets_A),
                          camera_pose=camera_pose_from(cal))
    options = BoutOptions(seed=0, duration_s=duration_s, each_technique=0)
    config = CallConfig()
    clips = render_clips(config)
    announcer = Announcer(config, clips, track=CallTrack(clips))
    events = RefereeScript([ScriptEvent(t, c) for t, c in script])
    referee = RefereeSystem(robot, CHUDAN_RAD, sources=[ScriptSource(events)])
    recorder = Recorder()

    def observe(builder, station):
        builder.AddSystem(recorder)
        builder.Connect(station.GetOutputPort("plant_state"), recorder.get_input_port())
    b = make_bout(scenario, cal, robot, model, rules=MatchRules(techniques=["men", "kote"]),
                  options=options, announcer=announcer, referee=referee, observe=observe)
    b.recorder = recorder
    return b, play_bout(b, options), robot


@pytest.fixture(scope="module")
def bout():
    return refereed_bout(SCRIPT, 5.0)


def strikes_of(result):
    return [StrikeEvent(i + 1, s.technique, s.outcome.first_hit_time_s if s.outcome else math.nan,
                        bool(s.outcome and s.outcome.result == "valid_hit"))
            for i, s in enumerate(result.strikes)]


def test_every_strike_is_called_before_its_contact_and_none_goes_uncalled(bout):
    b, result, _ = bout
    strikes = strikes_of(result)
    figures = call_figures(result.calls, strikes)
    assert figures["strikes_with_contact"] >= 1
    assert figures["announced_before_contact_rate"] == 1.0
    assert figures["uncalled_strikes"] == 0
    assert figures["call_latency_ms_max"] <= 20.0
    # each call starts before the planner was even asked, and long before the contact
    for s, c in zip(result.strikes, result.calls):
        assert c.technique == s.technique and c.passed_on
        assert c.start_s < s.contact_time_s - 0.2
    # the calls are a WAV track on the bout's timeline
    samples = b.announcer.track.samples(result.sim_s)
    rate = 22050
    loud = np.flatnonzero(np.abs(samples) > 500) / rate
    assert loud.min() == pytest.approx(result.calls[0].start_s, abs=0.1)
    assert len(samples) / rate >= result.sim_s


def test_the_track_is_written_as_one_wav_file(bout, tmp_path):
    b, result, _ = bout
    path = b.announcer.track.write(tmp_path / "calls.wav", result.sim_s)
    with wave.open(str(path)) as w:
        assert w.getnchannels() == 1 and w.getframerate() == 22050
        assert w.getnframes() / 22050 >= result.sim_s


def test_mate_halts_the_swing_along_its_path_and_nothing_moves_until_hajime(bout):
    b, result, robot = bout
    ref = result.referee
    scripted = [c for c in ref.commands if c.source == "script"]
    assert [c.command for c in scripted] == [c for _, c in SCRIPT]
    assert scripted[2].note == "already halted"          # 待て twice
    times, q = result.commands
    figures = halt_figures(ref, times, q)
    # one command in the 待て's first tick (the stop's rest), kept until はじめ
    assert figures["commands_after_halt"] == 0 and figures["halt_fallbacks"] == 0
    assert figures["halts_during_move"] == 1
    assert 0 < figures["halt_latency_ms_max"] <= 2 * 1e3 * ref_period(b)
    halt = ref.halts[0]
    assert halt.during_move and not halt.fallback and halt.stopped_s == halt.command_s
    # The arm itself brakes within the joint limits and is at rest on the command well
    # before はじめ. (Its accelerations are checked on the servo model and the emulator,
    # test_match_brake.py: the simulated servos' PD exceeds the planner's acceleration
    # limits in every swing of the bout, braked or not.)
    t, qa, va = b.recorder.motion()
    inside = (t >= 0.55) & (t <= 1.4)
    assert (np.abs(va[inside]).max(axis=0) <= np.asarray(robot.velocity_limit_rad_s) * 1.05).all()
    assert (qa[inside] >= robot.lower + robot.offsets - 1e-3).all()
    assert (qa[inside] <= robot.upper + robot.offsets + 1e-3).all()
    rest = (t > halt.command_s + halt.brake_s + 0.1) & (t < 1.4)
    assert np.abs(va[rest]).max() < 0.05
    held = q[:, (times > 0.55) & (times < 1.4)]
    np.testing.assert_allclose(qa[rest][-1], held[:, -1] + robot.offsets, atol=0.02)
    # the halted kote never lands; the men after はじめ does, and scores
    assert result.strikes[0].technique == "kote" and result.strikes[0].outcome.result == "miss"
    clock = judge(result.calls, strikes_of(result), ref)
    assert clock.points["us"] == sum(s.outcome.result == "valid_hit" and 1.4 < s.outcome.first_hit_time_s
                                     < 3.6 for s in result.strikes) >= 1
    # the hit judge gave the referee the same points during the bout, each after its hit
    given = [c for c in ref.commands if c.source == "judge"]
    assert [c.command for c in given] == ["point_us"] * clock.points["us"]
    hits = [e.at_s for e in clock.events if e.kind == "point"]
    assert all(h < c.time_s for h, c in zip(hits, given))


def ref_period(b):
    return b.referee.period_s


def test_yame_ends_the_match_back_in_chudan(bout):
    _, result, _ = bout
    ref = result.referee
    assert ref.clock.ended
    times, q = result.commands
    assert ref.mode == "ended" and ref.free                 # back in chudan, then free
    np.testing.assert_allclose(q[:, -1], CHUDAN_RAD, atol=1e-6)
    # nothing new after 止め: the selector stays disabled
    assert all(s.start_s < 3.6 for s in result.strikes)


def test_a_debug_strike_is_called_and_struck_outside_the_fight():
    """The operator's debug men while waiting in chudan: called, struck at the target the
    camera sees, then back to waiting; the selector chooses nothing else."""
    _, result, _ = refereed_bout([(0.35, "debug_men")], 2.0)
    assert [s.technique for s in result.strikes] == ["men"]
    assert result.strikes[0].planned and result.strikes[0].outcome.result == "valid_hit"
    assert result.calls[0].technique == "men" and result.calls[0].start_s < \
        result.strikes[0].outcome.first_hit_time_s
    assert result.referee.mode == "waiting"


@pytest.mark.slow
def test_the_judges_second_point_ends_the_match_as_yame_does():
    """Best of three in the simulated bout: the hit judge's second point ends the match
    there and then -- no strike after it, back in chudan, then free -- long before the
    script's 止め (refused: the match has ended)."""
    b, result, _ = refereed_bout([(0.2, "hajime"), (7.5, "yame")], 8.0)
    ref = result.referee
    assert ref.ended_by == "us reached 2 points" and ref.clock.winner == "us"
    given = [c for c in ref.commands if c.source == "judge"]
    assert [c.command for c in given] == ["point_us", "point_us"]
    decided = given[-1].time_s
    assert decided < 7.0
    assert [(c.source, c.accepted, c.time_s) for c in ref.commands if c.command == "yame"] == [
        ("decision", True, decided), ("script", False, pytest.approx(7.5))]
    assert all(s.start_s < decided for s in result.strikes)
    assert ref.mode == "ended" and ref.free
    times, q = result.commands
    np.testing.assert_allclose(q[:, -1], CHUDAN_RAD, atol=1e-6)
    # the post-hoc judge agrees: the same two points, the match over at the second
    clock = judge(result.calls, strikes_of(result), ref)
    assert clock.points == {"us": 2, "them": 0} and clock.ended
