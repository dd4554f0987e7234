"""The Announcer system: every strike request is called out before it goes on to the planner.

It sits between the StrikeSelector and the StrikePlanner. A new request is
called (the technique's clip starts on the speaker and on the track) and only
then passed on, in the same update: a strike the planner gets has always been
called, and its contact comes a whole wind-up after the call started.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from shunjun_drake.match.calls import AlsaPlayer, AudioUnavailable, CallConfig, CallTrack, Clip
from shunjun_drake.planning.strike import StrikeRequest

log = logging.getLogger(__name__)


@dataclass
class CallRecord:
    """One call, in bout time [s]."""
    request_id: int
    technique: str
    request_s: float          # when the selector made the request (its history's time)
    start_s: float            # when the call started (and the request went on)
    end_s: float              # when the clip ends
    latency_ms: float         # request -> sound: the bout's wait plus the player's [ms]
    passed_on: bool           # False: held back (no audio and calls.no_audio "hold")
    audio: str = "track"      # "played", "track" (no speaker: simulation), "failed: why"


@dataclass
class _State:
    passed: StrikeRequest = field(default_factory=lambda: StrikeRequest(request_id=0))
    seen_id: int = 0
    calls: list = field(default_factory=list)


class Announcer(LeafSystem):
    """Calls each new strike request out, then passes it on.

    .. pydrake_system::

        name: Announcer
        input_ports:
        - request
        - history
        output_ports:
        - request
        - calls

    ``request`` in: the StrikeSelector's request. ``history`` (optional): the
    selector's attack history, whose last time is the request's time (for the
    latency). ``request`` out: the last request that was called (its id 0 until
    then), for the planner. ``calls``: the list of CallRecord so far.

    Every `period_s` a request with a new id is called: the clip starts on the
    `player` (an AlsaPlayer, or None in simulation) and is put on the `track`
    (a CallTrack, or None) at the current time. When the player fails
    (AudioUnavailable) the scenario's ``no_audio`` decides: "hold" keeps the
    request back (not struck), "strike" passes it on with a warning.
    """

    def __init__(self, config: CallConfig, clips: dict[str, Clip], *,
                 player: AlsaPlayer | None = None, track: CallTrack | None = None,
                 period_s: float = 0.005):
        super().__init__()
        self._config = config.validate()
        self._clips = clips
        self._player = player
        self._track = track
        self._request = self.DeclareAbstractInputPort("request", AbstractValue.Make(StrikeRequest()))
        self._history = self.DeclareAbstractInputPort("history", AbstractValue.Make([]))
        self._state = self.DeclareAbstractState(AbstractValue.Make(_State()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "request", lambda: AbstractValue.Make(StrikeRequest(request_id=0)),
            lambda c, o: o.set_value(c.get_abstract_state(int(self._state)).get_value().passed),
            prerequisites_of_calc={self.all_state_ticket()})
        self.DeclareAbstractOutputPort(
            "calls", lambda: AbstractValue.Make([]),
            lambda c, o: o.set_value(list(c.get_abstract_state(int(self._state)).get_value().calls)),
            prerequisites_of_calc={self.all_state_ticket()})

    @property
    def track(self) -> CallTrack | None:
        return self._track

    def _update(self, context, state):
        if not self._request.HasValue(context):
            return EventStatus.DidNothing()
        request = self._request.Eval(context)
        s = context.get_abstract_state(int(self._state)).get_value()
        if request.request_id <= 0 or request.request_id == s.seen_id:
            return EventStatus.DidNothing()
        now = context.get_time()
        history = self._history.Eval(context) if self._history.HasValue(context) else []
        asked = history[-1].time_s if history else now
        technique = request.technique
        audio, player_s, passed = "track", 0.0, True
        if self._player is not None:
            try:
                player_s = self._player.play(technique)
                audio = "played"
            except AudioUnavailable as e:
                audio = f"failed: {e}"
                passed = self._config.no_audio == "strike"
                log.warning("call %r (strike %d) not heard: %s; %s", technique,
                            request.request_id, e,
                            "striking without it (calls.no_audio: strike)" if passed else
                            "the strike is held back (calls.no_audio: hold)")
        end = now + self._clips[technique].duration_s
        if self._track is not None and passed:
            end = self._track.add(technique, now + player_s)
        record = CallRecord(request.request_id, technique, asked, now + player_s, end,
                            (now - asked + player_s) * 1e3 if math.isfinite(asked) else math.nan,
                            passed, audio)
        new = _State(request if passed else s.passed, request.request_id, s.calls + [record])
        state.get_mutable_abstract_state(int(self._state)).set_value(new)
        return EventStatus.Succeeded()
