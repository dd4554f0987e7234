"""`shunjun run`'s officials (app/officiate.py): who is made, and the halt's reaction figure."""

import numpy as np
import pytest

from shunjun_drake.app.officiate import make_officials, reaction_ms
from shunjun_drake.errors import ConfigError
from shunjun_drake.match.calls import AudioUnavailable
from shunjun_drake.match.commands import RefereeScript, ScriptEvent, load_referee_script
from shunjun_drake.robot import RobotParams
from shunjun_drake.station import load_scenario


def test_officials_announcer_always_referee_only_with_a_source():
    scenario, robot = load_scenario("hil"), RobotParams()
    with make_officials(scenario, robot) as alone:
        assert alone.announcer is not None and alone.referee is None and alone.player is None
    script = RefereeScript([ScriptEvent(0.5, "hajime"), ScriptEvent(3.0, "yame")])
    with make_officials(scenario, robot, script=script) as refereed:
        assert refereed.referee is not None and refereed.track is not None


def test_a_bad_referee_script_is_refused_naming_the_fix(tmp_path):
    bad = tmp_path / "ref.yaml"
    bad.write_text("events:\n  - {time_s: 2.0, command: hajime}\n  - {time_s: 1.0, command: mate}\n")
    with pytest.raises(ConfigError, match="time order"):
        load_referee_script(bad)


def test_reaction_is_the_first_slower_command_after_the_halt():
    times = np.arange(0.0, 0.2, 0.01)
    speed = np.r_[np.full(10, 0.02), np.linspace(0.02, 0.0, 6)[1:], np.zeros(5)]
    speed[10] = 0.02                     # the sample right after the 待て is still the plan's
    commands = np.tile(np.cumsum(speed), (5, 1))
    assert reaction_ms(times, commands, 0.095, 0.16) == pytest.approx(15.0)
    assert reaction_ms(times, np.zeros((5, times.size)), 0.095, 0.095) == 0.0   # at rest
    jump = np.tile(np.cumsum(np.r_[np.full(10, 0.02), 0.3, np.zeros(9)]), (5, 1))
    assert reaction_ms(times, jump, 0.095, 0.1) == pytest.approx(5.0)   # the brake command


def test_without_an_audio_device_the_bout_holds_or_strikes_as_the_scenario_says(caplog):
    """No such device (aplay cannot open it): ``no_audio: hold`` refuses before the bout,
    naming the device and the policy; ``strike`` fights on without the player, warned."""
    robot = RobotParams()
    hold = load_scenario("hil", data="calls: {device: 'hw:97,0', no_audio: hold}")
    with pytest.raises(AudioUnavailable, match="hw:97,0"):
        make_officials(hold, robot, play=True)
    strike = load_scenario("hil", data="calls: {device: 'hw:97,0', no_audio: strike}")
    with make_officials(strike, robot, play=True) as officials:
        assert officials.player is None and officials.announcer is not None
    assert "no_audio: strike" in caplog.text
