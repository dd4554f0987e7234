"""The calls: rendered by espeak-ng at start-up, played through a real aplay, held without audio."""

import math
import shutil
import subprocess

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from shunjun_drake.errors import ConfigError, ModelFileError
from shunjun_drake.match.announcer import Announcer
from shunjun_drake.match.calls import AlsaPlayer, AudioUnavailable, CallConfig, CallTrack, render_clips
from shunjun_drake.planning.strike import StrikeRequest
from shunjun_drake.rules import TECHNIQUES
from shunjun_drake.station.scenario import load_scenario

pytestmark = pytest.mark.skipif(not shutil.which("espeak-ng") or not shutil.which("aplay"),
                                reason="espeak-ng and alsa-utils (apt) are needed")


@pytest.fixture(scope="module")
def clips():
    return render_clips(CallConfig())


def test_the_four_calls_are_spoken_at_start_up(clips):
    assert sorted(clips) == sorted(TECHNIQUES)
    for c in clips.values():
        assert 0.1 < c.duration_s < 1.5 and np.abs(c.samples).max() > 1000


def test_the_teams_own_clips_are_read_and_bad_ones_named(tmp_path, clips):
    track = CallTrack(clips)
    track.add("men", 0.0)
    names = {}
    for t in TECHNIQUES:
        names[t] = str(track.write(tmp_path / f"{t}.wav", 0.5))
    own = render_clips(CallConfig(source="clips", clips=names))
    assert own["men"].duration_s == pytest.approx(0.5, abs=0.01)
    with pytest.raises(ConfigError, match="no clip for"):
        render_clips(CallConfig(source="clips", clips={"men": names["men"]}))
    (tmp_path / "bad.wav").write_text("not audio")
    with pytest.raises(ConfigError, match="not a PCM WAV"):
        render_clips(CallConfig(source="clips", clips={**names, "do": str(tmp_path / "bad.wav")}))
    with pytest.raises(ModelFileError, match="no such file"):
        render_clips(CallConfig(source="clips", clips={**names, "do": str(tmp_path / "x.wav")}))


def test_a_call_plays_through_aplay_at_its_next_chunk(clips):
    """Each call starts at the feeder's next chunk behind the ALSA buffer: by design at most
    one chunk plus the buffer, within 20 ms. The measured ms are benchmarks/match.py's
    figures (player_latency_ms_*): a wall-clock bound here would fail on a busy machine."""
    config = CallConfig(device="null")
    assert config.chunk_s + 2 * config.chunk_s <= 0.020       # one chunk's wait + the buffer
    player = AlsaPlayer(config, clips)
    try:
        assert player.buffer_s == pytest.approx(2 * config.chunk_s, rel=0.01)
        latencies = [player.play(t) for t in TECHNIQUES]
        assert player.error is None and player._proc.poll() is None   # aplay took every call
    finally:
        player.close()
    # each call's first chunk was written after play() queued it, and waits behind the buffer
    assert all(math.isfinite(x) and x >= player.buffer_s for x in latencies), latencies


def no_device() -> bool:
    return subprocess.run(["aplay", "-l"], capture_output=True).returncode != 0 or \
        b"no soundcards" in subprocess.run(["aplay", "-l"], capture_output=True).stderr


def _announce(config, clips, player):
    ann = Announcer(config, clips, player=player, track=CallTrack(clips))
    sim = Simulator(ann)
    ctx = sim.get_mutable_context()
    ann.GetInputPort("request").FixValue(ctx, StrikeRequest(technique="kote", request_id=1))
    sim.AdvanceTo(0.02)
    return ann.GetOutputPort("request").Eval(ctx), ann.GetOutputPort("calls").Eval(ctx)


def dead_player(clips) -> AlsaPlayer:
    """A real player whose aplay has died (the device went away)."""
    player = AlsaPlayer(CallConfig(device="null"), clips)
    player._proc.kill()
    player._proc.wait()
    return player


def test_without_audio_the_scenario_says_hold_or_strike(clips):
    if no_device():
        with pytest.raises(AudioUnavailable, match="no_audio"):
            AlsaPlayer(CallConfig(device="default"), clips)
    for policy, passed_id in (("hold", 0), ("strike", 1)):
        player = dead_player(clips)
        try:
            passed, calls = _announce(CallConfig(no_audio=policy), clips, player)
        finally:
            player.close()
        assert passed.request_id == passed_id and calls[0].passed_on == (policy == "strike")
        assert calls[0].audio.startswith("failed")


def test_a_request_goes_on_only_once_called(clips):
    player = AlsaPlayer(CallConfig(device="null"), clips)
    try:
        passed, calls = _announce(CallConfig(), clips, player)
    finally:
        player.close()
    assert passed.request_id == 1 and calls[0].audio == "played" and calls[0].technique == "kote"
    # the request went on as its call started: at the player's latency (its ms figure is the
    # benchmark's), after the request and no sooner than the ALSA buffer
    c = calls[0]
    assert c.latency_ms == pytest.approx((c.start_s - c.request_s) * 1e3)
    assert c.latency_ms >= player.buffer_s * 1e3 and c.end_s > c.start_s


def test_the_scenario_names_the_calls_and_what_to_do_without_audio():
    s = load_scenario("sim", data="calls: {no_audio: strike, device: 'null'}")
    assert s.calls.no_audio == "strike" and s.calls.device == "null"
    assert load_scenario("sim").calls.no_audio == "hold"
    with pytest.raises(ConfigError, match="no_audio"):
        load_scenario("sim", data="calls: {no_audio: shout}")
    with pytest.raises(ConfigError, match="speed_wpm"):
        load_scenario("sim", data="calls: {speed_wpm: 5000}")
