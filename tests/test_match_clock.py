"""The match clock and score (ROBO-剣: 3 minutes, first to 2 points, 2 fouls = 1 point, one time-out)."""

from types import SimpleNamespace

import pytest

from shunjun_drake.errors import ConfigError
from shunjun_drake.match.announcer import CallRecord
from shunjun_drake.match.clock import ClockRules, MatchClock
from shunjun_drake.match.figures import StrikeEvent, judge
from shunjun_drake.match.status import CommandRecord


def test_the_clock_runs_only_between_hajime_and_mate():
    c = MatchClock()
    assert c.remaining_s(0.0) == 180.0 and not c.running
    c.start(10.0)
    assert c.elapsed_s(40.0) == pytest.approx(30.0)
    c.halt(40.0)
    c.halt(45.0)                                   # 待て twice: nothing more
    assert c.elapsed_s(100.0) == pytest.approx(30.0)
    c.start(100.0)
    assert c.elapsed_s(130.0) == pytest.approx(60.0)
    assert [e.kind for e in c.events] == ["start", "halt", "start"]
    assert c.status(130.0).startswith("2:00.0 0-0")


def test_time_up_ends_the_match_and_the_side_ahead_wins():
    c = MatchClock()
    c.start(0.0)
    c.point(5.0, "us", "men")
    assert c.tick(179.9)
    assert not c.tick(180.0) and c.ended and c.winner == "us"
    assert c.elapsed_s(500.0) == 180.0
    with pytest.raises(ConfigError, match="ended"):
        c.start(200.0)
    c.point(201.0, "them")                         # after the end: no change
    assert c.points == {"us": 1, "them": 0}


def test_a_level_time_up_is_a_draw():
    c = MatchClock(ClockRules(duration_s=10.0))
    c.start(0.0)
    assert not c.tick(10.0) and c.winner is None
    assert "draw" in c.status(10.0)


def test_first_to_two_points_wins_at_once():
    c = MatchClock()
    c.start(0.0)
    c.point(1.0, "them", "kote")
    c.point(2.0, "us", "do")
    assert not c.ended
    c.point(3.0, "us", "tsuki")
    assert c.ended and c.winner == "us" and not c.running
    assert c.events[-1].kind == "end" and c.events[-1].time_s == pytest.approx(3.0)


def test_two_fouls_give_the_opponent_a_point():
    c = MatchClock()
    c.start(0.0)
    c.foul(1.0, "us", "dropped the shinai")
    assert c.points == {"us": 0, "them": 0}
    c.foul(2.0, "us", "breakage")
    assert c.points == {"us": 0, "them": 1}
    c.foul(3.0, "us")
    c.foul(4.0, "us")
    assert c.ended and c.winner == "them"


def test_one_time_out_stops_the_clock_and_counts_as_a_foul():
    c = MatchClock()
    c.start(0.0)
    c.timeout(30.0, "us")
    assert not c.running and c.fouls["us"] == 1 and c.elapsed_s(90.0) == pytest.approx(30.0)
    with pytest.raises(ConfigError, match="time-out"):
        c.timeout(40.0, "us")
    c.timeout(40.0, "them")                        # each side has its own
    assert c.fouls == {"us": 1, "them": 1}


def test_bad_sides_techniques_and_rules_are_refused():
    c = MatchClock()
    with pytest.raises(ConfigError, match="side"):
        c.point(0.0, "referee")
    with pytest.raises(ConfigError, match="technique"):
        c.point(0.0, "us", "kick")
    with pytest.raises(ConfigError, match="points_to_win"):
        MatchClock(ClockRules(points_to_win=0))


def test_the_judges_points_carry_the_match_time_of_their_hits():
    """The score is kept on the referee's clock: a hit 1 s after the second はじめ, after
    2 s of fighting and a 待て, scores at 3 s of match time (bout time 6 s); a hit while
    halted or before はじめ scores nothing."""
    commands = [CommandRecord(1.0, "hajime", "script", True), CommandRecord(3.0, "mate", "script", True),
                CommandRecord(5.0, "hajime", "script", True)]
    referee = SimpleNamespace(commands=commands, halts=[])
    calls = [CallRecord(k, "men", t - 0.5, t - 0.5, t - 0.3, 1.0, True)
             for k, t in ((1, 0.8), (2, 4.0), (3, 6.0), (4, 8.5))]
    strikes = [StrikeEvent(k, "men", t, True) for k, t in ((1, 0.8), (2, 4.0), (3, 6.0), (4, 8.5))]
    clock = judge(calls, strikes, referee)
    points = [e for e in clock.events if e.kind == "point"]
    assert [(e.time_s, e.at_s) for e in points] == [(3.0, 6.0), (5.5, 8.5)]
    assert clock.points["us"] == 2 and clock.ended
    assert clock.events[-1].kind == "end" and clock.events[-1].time_s == 5.5
