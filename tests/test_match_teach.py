"""Teach and replay on the ICS emulator: a hand moves the free servos, the robot plays it back."""

import contextlib
import json
import math

import numpy as np
import pytest

from shunjun_drake.cli import main
from shunjun_drake.errors import ConfigError, JointLimitError, ModelFileError
from shunjun_drake.ics.bus import IcsBus
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.ics.emulator import IcsEmulator, SteppedClock, default_servos
from shunjun_drake.match.teach import (
    TaughtMotion,
    load_motion,
    plan_replay,
    play_on_bus,
    record_motion,
    replay_rms_deg,
    save_motion,
    with_taught_windup,
)
from shunjun_drake.planning.certify import limit_report
from shunjun_drake.planning.collision import PathCollisionError
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import try_plan_strike
from shunjun_drake.planning.strike import StrikePlan, StrikeRequest
from shunjun_drake.planning.waypoints import load_waypoints
from shunjun_drake.resources import scenario_path
from shunjun_drake.robot import CHUDAN_RAD, RobotParams
from shunjun_drake.scene.opponent import OpponentPlacement
from shunjun_drake.station.scenario import load_scenario

CONFIG = IcsServos()
MAPS = CONFIG.joint_maps()
CHUDAN = np.array(CHUDAN_RAD)
#: The hand's sweep per joint [rad]: out and back over 2 s, at rest at both ends.
SWEEP = np.array([0.35, 0.5, -0.4, 0.6, 0.5])
DURATION_S = 2.0


def hand_posture(t: float) -> np.ndarray:
    return CHUDAN + SWEEP * 0.5 * (1 - math.cos(2 * math.pi * min(max(t, 0.0), DURATION_S)
                                                / DURATION_S))


#: The test bus's reply margin [s] and retries: generous, so that a busy machine's late
#: emulator thread is waited for (the defaults, IcsServos().timeout_s, stay for the real bus).
BUS_TIMEOUT_S, BUS_RETRIES = 0.5, 3


class Hand:
    """A person holding the arm: the posture of the sweep at the time since `start` (by
    default from the first time a free servo is read, when the recording begins)."""

    def __init__(self, start: float | None = None):
        self.start = start

    def __call__(self, sid, now):
        if self.start is None:
            self.start = now
        return MAPS[sid].to_ics(float(hand_posture(now - self.start)[sid]))


class BusClock(SteppedClock):
    """Time that passes only by the loop's sleeps and `exchange_s` per answered command,
    shared by the emulator and the loop: the schedule, the hand and the servos' motion do
    not depend on how fast a busy machine runs (the bus's own waits stay wall-clock)."""

    def __init__(self, exchange_s: float = 0.0005):
        super().__init__()
        self.exchange_s = exchange_s

    def sleep(self, dt: float) -> None:
        self.t += max(0.0, dt)

    def answered(self) -> float:
        self.t += self.exchange_s
        return self.t


@contextlib.contextmanager
def emulated_arm(versions="3.5", hand=None, clock=None):
    """The ICS emulator (moving in `clock`'s time, default the wall clock) and a bus on it,
    the arm held in chudan."""
    servos = default_servos()
    for s in servos:
        s.ics_version = versions
    kw = {} if clock is None else {"clock": clock.answered}
    with IcsEmulator(servos, hand=hand, **kw) as emu, \
            IcsBus(emu.port, CONFIG.baudrate, timeout_s=BUS_TIMEOUT_S, retries=BUS_RETRIES) as bus:
        for j, sid in enumerate(CONFIG.ids):          # hold chudan first
            bus.set_position(sid, MAPS[j].to_ics(CHUDAN[j]))
        for s in emu.servos.values():
            s.position_ics = float(s.target_ics)
        yield emu, bus


@pytest.fixture
def rig(request):
    clock, hand = BusClock(), Hand()
    with emulated_arm(getattr(request, "param", "3.5"), hand, clock) as (emu, bus):
        yield emu, bus, hand, clock


def teach(bus, hand, clock, name="wave"):
    hand.start = clock()
    return record_motion(bus, CONFIG, name, duration_s=DURATION_S, clock=clock, sleep=clock.sleep)


@pytest.mark.parametrize("rig", ["3.5", "3.6"], indirect=True)
def test_a_hand_motion_is_recorded_at_50_hz_and_replayed_within_1_deg(rig, tmp_path):
    emu, bus, hand, clock = rig
    motion = teach(bus, hand, clock)
    assert motion.read == ("ics36" if emu.servos[0].ics_version == "3.6" else "free_reply")
    assert np.median(np.diff(motion.times_s)) <= 1 / 50 + 1e-3 and motion.rate_hz >= 45
    # every sample lies on the hand's path (its five reads are a few ms apart)
    truth = np.array([hand_posture(t) for t in np.linspace(0, DURATION_S, 4001)])
    assert replay_rms_deg(motion.positions_rad, truth) < 0.3
    assert np.degrees(np.ptp(motion.positions_rad, axis=0)).min() > 15      # it did move
    assert all(not s.free for s in emu.servos.values())      # held where the hand left it
    path = save_motion(motion, tmp_path / "wave.npz")
    with pytest.raises(ConfigError, match="--force"):
        save_motion(motion, path)
    save_motion(motion, path, force=True)
    again = load_motion(path)
    np.testing.assert_array_equal(again.positions_rad, motion.positions_rad)
    model = PlanningModel(RobotParams())
    start = motion.positions_rad[-1]
    traj = plan_replay(again, model, start)
    times, replayed = play_on_bus(bus, CONFIG, traj, clock=clock, sleep=clock.sleep)
    rms = replay_rms_deg(motion.positions_rad, replayed)
    assert rms <= 1.0, rms
    # the replay is timed within every limit (its cubic pieces' exact extremes)
    r = RobotParams()
    report = limit_report(traj, r.lower, r.upper, r.velocity_limit, r.acceleration_limit)
    assert report.max_velocity_ratio <= 1.0 + 1e-6 and report.max_acceleration_ratio <= 1.0 + 1e-6
    assert times[-1] == pytest.approx(traj.end_time())


def test_a_taught_motion_that_breaks_a_limit_or_collides_is_refused():
    robot = RobotParams()
    model = PlanningModel(robot)
    t = np.linspace(0, 1, 51)
    beyond = CHUDAN + np.outer(t, [0, 0, 0, 0, 0])
    beyond[30:, 2] = robot.upper[2] + 0.05
    with pytest.raises(JointLimitError, match=r"elbow_pitch.* at 0\.60 s"):
        plan_replay(TaughtMotion("too_far", t, beyond, [2]), model, CHUDAN)
    into_floor = CHUDAN + np.outer(t, np.array([-1.5, 0, 0, 0, 0]) - CHUDAN)
    with pytest.raises(PathCollisionError, match=r"floor.* at t = \d"):
        plan_replay(TaughtMotion("floor", t, into_floor, [0, 2, 4]), model, CHUDAN)


def test_bad_motion_files_and_options_are_named(tmp_path):
    with pytest.raises(ModelFileError, match="teach record"):
        load_motion(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(ConfigError, match="not a taught motion"):
        load_motion(tmp_path / "junk.npz")
    m = TaughtMotion("x", np.array([0.0, 0.0]), np.zeros((2, 5)), [0])
    save_motion(m, tmp_path / "x.npz")
    with pytest.raises(ConfigError, match="do not increase"):
        load_motion(tmp_path / "x.npz")
    with pytest.raises(ConfigError, match="50 Hz"):
        record_motion(None, CONFIG, "slow", duration_s=1.0, rate_hz=20.0)
    with pytest.raises(ConfigError, match="joints"):
        record_motion(None, CONFIG, "x", duration_s=1.0, joints=[7])


def test_the_emulator_refuses_a_hand_on_a_servo_under_torque():
    with IcsEmulator() as emu, IcsBus(emu.port, 1250000) as bus:
        bus.set_position(0, 7600)
        with pytest.raises(ValueError, match="torque on"):
            emu.move_by_hand(0, 8000)
        bus.free(0)
        emu.move_by_hand(0, 8000)
        assert bus.free(0) == 8000


def test_a_taught_posture_winds_up_a_technique():
    """A posture taught near the front wind-up becomes men's wind-up: the plan swings
    through it and lands."""
    robot = RobotParams()
    taught = [-0.98, -0.03, 2.38, 0.0, 0.02]
    w = with_taught_windup(load_waypoints(robot=robot), "taught_front", taught, "men", "front",
                           robot)
    assert w.techniques["men"].windup["front"][0] == "taught_front"
    model = PlanningModel(robot, opponent=OpponentPlacement())
    target = model.target_centre_O_to_A("men")
    plan = try_plan_strike(StrikeRequest("men", [float(v) for v in target], "", 1), model=model,
                           waypoints=w)
    assert isinstance(plan, StrikePlan), plan
    np.testing.assert_allclose(plan.postures_servo[1], taught, atol=1e-9)
    with pytest.raises(ConfigError, match="side"):
        with_taught_windup(w, "t", CHUDAN, "men", "left", robot)


def test_shunjun_teach_record_and_play_on_the_emulator(tmp_path, capsys):
    """The commands on the wall clock: the figures they print are the saved motion's and the
    replay's (the 50 Hz schedule and the 1 deg replay are checked above in bus time, where a
    busy machine cannot slow them)."""
    scenario = tmp_path / "real.yaml"      # the shipped scenario with the test bus's margins
    scenario.write_text(scenario_path("real").read_text()
                        .replace("timeout_s: 0.02", f"timeout_s: {BUS_TIMEOUT_S}")
                        .replace("retries: 1", f"retries: {BUS_RETRIES}"))
    assert load_scenario(scenario).servos.timeout_s == BUS_TIMEOUT_S
    hand = Hand()
    # ICS 3.6 servos answer the recording's first read at once (a 3.5 one is silent for the
    # reply margin), so the hand, begun at that read, is recorded from the start of its sweep
    with emulated_arm("3.6", hand=hand) as (emu, bus):
        bus.close()                          # the command opens the port itself
        hand.start = None
        out = tmp_path / "wave.npz"
        common = ["--scenario", str(scenario), "--port", emu.port]
        args = ["teach", "record", "wave", *common, "--seconds", str(DURATION_S),
                "--out", str(out)]
        assert main(args) == 0
        rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        motion = load_motion(out)
        assert rec["samples"] == len(motion.times_s) >= 2 and min(rec["span_deg"]) > 15
        assert rec["rate_hz"] == pytest.approx(motion.rate_hz, abs=0.1)
        assert motion.times_s[-1] <= DURATION_S + 0.5         # read for --seconds
        assert main(args) == 2                               # not replaced without --force
        assert "--force" in capsys.readouterr().err
        assert main(["teach", "play", "wave", *common, "--file", str(out)]) == 0
        play = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert play["motion"] == "wave" and 0 <= play["teach_replay_rms_deg"] < 10
        assert main(["teach", "record", "bad/name", *common]) == 2
