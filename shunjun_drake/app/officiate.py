"""The match's officials on `shunjun run`'s bout: the Announcer, the referee and their record.

:func:`make_officials` makes what app/bout.py's make_bout takes: the Announcer
always (every strike called before it goes on; on hardware played through
``aplay`` on the scenario's ``calls.device``, on hardware in the loop and in
simulation only on the track), and a RefereeSystem when a command can come:
from a ``--referee-script`` (YAML, match/commands.py's loader), the operator's
keyboard (stdin a terminal: match/keyboard.py, with its status line), and
Meshcat buttons (a Meshcat open). Without any, the robot fights from the start
as it did before.

:func:`match_figures` records the match after the bout: the calls, the
referee's commands and the score into the run log (``/match/call``,
``/match/referee``, ``/match/score``), the calls' WAV track beside the log
(``NAME.calls.wav``), and the figures for the JSON line: the
announced-before-contact rate and call latency, the 待て's reaction and time
to rest, the commands after a halt, the free latency and the score.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from shunjun_drake.ics.emulator import read_byte_log
from shunjun_drake.ics.protocol import CMD_POSITION
from shunjun_drake.match.announcer import Announcer
from shunjun_drake.match.calls import AlsaPlayer, AudioUnavailable, CallTrack, render_clips
from shunjun_drake.match.commands import MeshcatButtons, QueueSource, RefereeScript, ScriptSource
from shunjun_drake.match.figures import (
    StrikeEvent,
    bus_halt_figures,
    call_figures,
    free_figures,
    halt_figures,
    judge,
)
from shunjun_drake.match.keyboard import KeyboardOperator, bus_health, status_line
from shunjun_drake.match.referee import RefereeSystem
from shunjun_drake.match.status import RefereeStatus
from shunjun_drake.robot import CHUDAN_RAD
from shunjun_drake.runlog.writer import active_log, write
from shunjun_drake.servo_status import ServoStatus

log = logging.getLogger(__name__)

#: How often the operator's status line is rewritten [s].
STATUS_PERIOD_S = 0.2
#: A command step this many times the swing's last one is a jump (halt_reaction_ms).
JUMP = 1.5


@dataclass
class Officials:
    """The Announcer, the RefereeSystem (None: no command can come) and what feeds them."""
    announcer: Announcer
    referee: RefereeSystem | None = None
    track: CallTrack | None = None
    player: AlsaPlayer | None = None
    keyboard: KeyboardOperator | None = None
    buttons: MeshcatButtons | None = None
    sources: list = field(default_factory=list)

    def close(self) -> None:
        for part in (self.player, self.keyboard, self.buttons):
            if part is not None:
                part.close()

    def __enter__(self) -> "Officials":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_officials(scenario, robot, *, script: RefereeScript | None = None,
                   keyboard: bool = False, meshcat=None, play: bool = False,
                   model=None) -> Officials:
    """The officials for one bout (see the module docstring); `script`: the referee's
    (match.load_referee_script); `play`: the calls through the speaker; `model`: the
    PlanningModel a 待て's brake is checked in (match/brake.py).

    Raises:
        AudioUnavailable: `play` and no audio device, with ``calls.no_audio: hold``.
    """
    config = scenario.calls.validate()
    clips = render_clips(config)
    player = None
    if play:
        try:
            player = AlsaPlayer(config, clips)
        except AudioUnavailable as e:
            if config.no_audio == "hold":
                raise
            log.warning("the calls are not heard (%s): striking without them "
                        "(calls.no_audio: strike)", e)
    track = CallTrack(clips)
    officials = Officials(Announcer(config, clips, player=player, track=track), track=track,
                          player=player)
    if script is not None:
        officials.sources.append(ScriptSource(script))
    if keyboard:
        queue = QueueSource("keyboard")
        officials.sources.append(queue)
        officials.keyboard = KeyboardOperator(queue)
    if meshcat is not None:
        officials.buttons = MeshcatButtons(meshcat)
        officials.sources.append(officials.buttons)
    if officials.sources:
        officials.referee = RefereeSystem(robot, CHUDAN_RAD, sources=officials.sources,
                                          model=model)
    return officials


class StatusLine(LeafSystem):
    """Rewrites the operator's status line (mode, clock, score, bus) every STATUS_PERIOD_S.

    .. pydrake_system::

        name: StatusLine
        input_ports:
        - referee
        - servo_status
    """

    def __init__(self, keyboard: KeyboardOperator):
        super().__init__()
        self._keyboard = keyboard
        self._referee = self.DeclareAbstractInputPort("referee",
                                                      AbstractValue.Make(RefereeStatus()))
        self._servo = self.DeclareAbstractInputPort("servo_status",
                                                    AbstractValue.Make(ServoStatus()))
        self.DeclarePeriodicPublishEvent(STATUS_PERIOD_S, 0.0, self._show)

    def _show(self, context):
        servo = self._servo.Eval(context) if self._servo.HasValue(context) else None
        self._keyboard.show_status(status_line(self._referee.Eval(context), context.get_time(),
                                               bus=bus_health(servo) if servo else ""))
        return EventStatus.Succeeded()


def add_observers(officials: Officials):
    """make_bout's `observe` hook: the keyboard's status line on the referee's status."""
    def observe(builder, station):
        if officials.keyboard is None or officials.referee is None:
            return
        line = builder.AddNamedSystem("status_line", StatusLine(officials.keyboard))
        builder.Connect(officials.referee.GetOutputPort("referee"), line.GetInputPort("referee"))
        builder.Connect(station.GetOutputPort("status"), line.GetInputPort("servo_status"))
    return observe


def reaction_ms(times: np.ndarray, commands: np.ndarray, t0_s: float, rest_s: float) -> float:
    """From a 待て at t0_s to the first command sample that leaves the swing's pace: slower
    than the last step before it (a stop begun), or a jump (the one brake command) [ms];
    0 when the command was not changing at the 待て."""
    speed = np.r_[0.0, np.abs(np.diff(commands, axis=1)).max(axis=0)]
    before = np.flatnonzero(times <= t0_s)
    if before.size == 0 or speed[before[-1]] <= 1e-9:
        return 0.0
    pace = speed[before[-1]]
    after = np.flatnonzero((times > t0_s) & ((speed < pace) | (speed > JUMP * pace)))
    return float((times[after[0]] - t0_s) * 1e3) if after.size else (rest_s - t0_s) * 1e3


def strike_events(result) -> list[StrikeEvent]:
    """The bout's strikes for the match's judge: first contact of any kind, the verdict."""
    out = []
    for i, s in enumerate(result.strikes):
        contacts = s.outcome.contacts if s.outcome else []
        out.append(StrikeEvent(i + 1, s.technique,
                               min((c.time_s for c in contacts), default=math.nan),
                               bool(s.outcome and s.outcome.valid)))
    return out


def match_figures(result, officials: Officials, *, byte_log=None) -> dict:
    """Log the match (calls, referee, score; the WAV track beside the log) and its figures.

    The halt figures are read from the ICS emulator's byte log when there is one
    (`byte_log`: what reached the servos, when), else from the servo interface's
    sent commands on the real station, else from the referee's command output.
    ``halt_reaction_ms_max``: 待て (or relax, 止め) -> the first command that is not
    the swing's next; ``halt_latency_ms_max``: 待て -> the command no longer
    changing (the one brake command, match/brake.py); ``free_latency_ms_max``: the
    free request -> the free command (match/figures.py).
    """
    strikes = strike_events(result)
    calls = list(result.calls)
    for c in calls:
        write("/match/call", c.start_s, c)
    figures = {**call_figures(calls, strikes)}
    runlog = active_log()
    if runlog is not None and officials.track is not None:
        wav = runlog.path.with_suffix(".calls.wav")
        officials.track.write(wav, result.sim_s)
        figures["calls_wav"] = str(wav)
    ref = result.referee
    if ref is None:
        return _rounded(figures)
    for c in ref.commands:
        write("/match/referee", c.time_s, c)
    times, commands = result.commanded if result.commanded is not None else result.commands
    times, commands = np.asarray(times), np.asarray(commands)
    figures.update(halt_figures(ref, times, commands))
    reactions = [reaction_ms(times, commands, h.command_s,
                             h.stopped_s if math.isfinite(h.stopped_s) else h.command_s)
                 for h in ref.halts]
    figures["halt_reaction_ms_max"] = max(reactions) if reactions else math.nan
    figures.update(free_figures(ref))
    entries = read_byte_log(byte_log) if byte_log is not None else None
    if entries is not None:
        figures.update(bus_halt_figures(ref, entries), halt_figures_from="emulator byte log")
    clock = judge(calls, strikes, ref)
    score = {"us": clock.points["us"], "them": clock.points["them"],
             "events": [dataclasses.asdict(e) for e in clock.events]}
    write("/match/score", result.sim_s, score)
    figures.update(score={"us": score["us"], "them": score["them"]},
                   score_events=[f"{e.time_s:.2f} (bout {e.at_s:.2f} s) {e.kind} {e.side} "
                                 f"{e.detail}".rstrip() for e in clock.events
                                 if e.kind in ("point", "end")],
                   referee_commands=[f"{c.time_s:.2f} {c.command}{'' if c.accepted else ' (refused)'}"
                                     for c in ref.commands],
                   referee_mode=ref.mode,
                   **match_end_figures(ref, result.strikes, (times, commands), entries))
    return _rounded(figures)


def match_end_figures(ref: RefereeStatus, strikes, commanded, entries=None) -> dict:
    """How the referee's match ended: ``match_end`` ("MATCH-TIME (bout B s) WHY", None while
    it goes on), ``strikes_after_end`` (strikes asked for after it: 0), ``judge_points``
    (the points the hit judge gave during the bout), ``end_in_chudan_rad_max`` (the last
    servo command's largest distance from chudan) and, from the emulator's byte log
    `entries`, ``end_to_free_s`` (the accepted 止め -- the script's, or the decision's --
    to the first free command after it: the way back to chudan, then free)."""
    end = next((e for e in reversed(ref.clock.events) if e.kind == "end"), None)
    after = sum(s.start_s > end.at_s for s in strikes) if end is not None else 0
    times, q = commanded
    out = {"match_end": None if end is None else
           f"{end.time_s:.2f} (bout {end.at_s:.2f} s) {ref.ended_by or end.detail}",
           "strikes_after_end": after,
           "judge_points": sum(c.source == "judge" and c.command == "point_us" and c.accepted
                               for c in ref.commands),
           "end_in_chudan_rad_max": float(np.abs(np.asarray(q)[:, -1] - CHUDAN_RAD).max())
           if np.size(q) else math.nan}
    yame = next((c for c in ref.commands if c.command == "yame" and c.accepted), None)
    if entries is not None and yame is not None:
        freed = [t for t, b in entries if len(b) == 3 and (b[0] & 0xE0) == CMD_POSITION
                 and b[1] == b[2] == 0 and t > yame.wall_s]
        out["end_to_free_s"] = min(freed) - yame.wall_s if freed else math.nan
    return out


def _rounded(figures: dict) -> dict:
    return {k: (None if not math.isfinite(v) else round(v, 3)) if isinstance(v, float) else v
            for k, v in figures.items()}
