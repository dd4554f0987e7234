"""A legal match: the technique called before each strike, the referee, the operator, clock and score.

Modules: ``calls`` (the four calls rendered at start-up, the ALSA player, the WAV
track), ``announcer`` (the Announcer system), ``commands`` (the referee's and
operator's commands and their sources: script, keyboard queue, Meshcat buttons),
``halt`` (stops and moves along a certified path), ``brake`` (a 待て's one
command: the stop's rest, the servos' motion to it predicted and checked), ``referee`` and ``status`` (the
RefereeSystem and what it keeps), ``clock`` (match clock and score), ``figures``
(the match's figures from a bout's logs), ``keyboard`` (the operator's terminal),
``teach`` (teach and replay).
"""

from shunjun_drake.match.announcer import Announcer, CallRecord
from shunjun_drake.match.brake import Brake, plan_brake
from shunjun_drake.match.calls import AlsaPlayer, AudioUnavailable, CallConfig, CallTrack, render_clips
from shunjun_drake.match.clock import ClockRules, MatchClock
from shunjun_drake.match.commands import (
    COMMANDS,
    MeshcatButtons,
    QueueSource,
    RefereeScript,
    ScriptSource,
    load_referee_script,
)
from shunjun_drake.match.figures import (
    StrikeEvent,
    bus_halt_figures,
    call_figures,
    free_figures,
    halt_figures,
    judge,
    scores,
)
from shunjun_drake.match.keyboard import KEYS, KeyboardOperator, status_line
from shunjun_drake.match.referee import RefereeSystem
from shunjun_drake.match.status import RefereeStatus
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
