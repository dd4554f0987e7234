"""The hit judge during a bout (simulation and hardware in the loop): points as they are earned.

play_bout judges every strike after the bout for its figures; a match is
decided while it is fought, though: best of three ends at the second point
(match/clock.py), and the robot must stop then. :class:`LiveJudge` judges each
strike once its motion is over, the same way play_bout does afterwards (in
simulation from the hit monitor's contacts, on the real station from the
mirror's geometry over the measured motion: hits_geometry.py), and gives the
referee a ``point_us`` at once for a point (match/figures.py's :func:`scores`:
a valid hit, called with its technique before the contact, while fighting) --
as the operator's key does on the real robot (where there is no live judge:
:func:`judges_live`). The referee's clock counts it; at the
points that win the referee ends the match as 止め does (match/referee.py).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from shunjun_drake.camera.config import MirrorCamera
from shunjun_drake.hits import classify_strike, contacts_between
from shunjun_drake.hits_geometry import GeometryJudge, stopped_at_first_touch
from shunjun_drake.match.commands import QueueSource
from shunjun_drake.match.figures import StrikeEvent, scores

log = logging.getLogger(__name__)


def judges_live(station) -> bool:
    """True where a hit judge can see the hits: in simulation (the hit monitor) and on
    hardware in the loop (a MirrorCamera: the mirror has the true robot's geometry and the
    opponent where the scenario places it). On the real robot the referee's decisions
    are the operator's keys."""
    return not station.hardware or isinstance(station.scenario.camera, MirrorCamera)


class LiveJudge:
    """Judges a bout's strikes as they end and gives the referee its points.

    Args:
        bout: app/bout.py's Bout, with a referee and an announcer.
        context: the bout simulator's root context.
        read_contacts: on the simulated station, a callable that adds the hit monitor's
            newest contacts to `contact_log` (play_bout's); None on the real station.
        contact_log: the simulated station's hits.ContactLog (None on the real station).
    """

    def __init__(self, bout, context, *, read_contacts=None, contact_log=None):
        self._bout, self._context = bout, context
        self._read, self._log = read_contacts, contact_log
        self._geometry = GeometryJudge.for_station(bout.station) if bout.station.hardware \
            else None
        self.queue = QueueSource("judge")
        bout.referee.add_source(self.queue)
        self._judged: set[int] = set()
        #: (bout time, request id, technique) of every point given.
        self.points: list[tuple[float, int, str]] = []

    def _eval(self, system, port):
        return system.GetOutputPort(port).Eval(system.GetMyContextFromRoot(self._context))

    def _contacts(self, start_s: float, now_s: float) -> list:
        if self._geometry is None:
            self._read()
            return contacts_between(self._log.contacts(), start_s, math.inf)
        log_ = self._bout.plant_log.FindLog(self._context)
        times = log_.sample_times()
        inside = times >= start_s
        if not inside.any():
            return []
        contacts = self._geometry.contacts(times[inside], log_.data()[:, inside].T)
        # the mirror's shinai is not stopped by the target (hits_geometry.py)
        return stopped_at_first_touch(contacts_between(contacts, start_s, now_s + 1e-9))

    def step(self, now_s: float, strikes: dict) -> None:
        """Judge the strikes (play_bout's BoutStrikes by request id) whose motion is over:
        planned, past their contact, and the planner idle again."""
        busy = self._eval(self._bout.planner, "busy")[0] > 0.5
        if busy:
            return
        due = [(k, s) for k, s in sorted(strikes.items()) if k not in self._judged
               and s.planned and not s.aborted and s.contact_time_s <= now_s]
        if not due:
            return
        calls = {c.request_id: c for c in self._eval(self._bout.announcer, "calls")}
        referee = self._eval(self._bout.referee, "referee")
        for k, s in due:
            self._judged.add(k)
            window = self._contacts(s.start_s, now_s)
            outcome = classify_strike(window, s.technique)
            first = min((c.time_s for c in window), default=math.nan)
            event = StrikeEvent(k, s.technique, first, bool(outcome.valid))
            if np.isfinite(first) and scores(event, calls.get(k), referee):
                self.points.append((now_s, k, s.technique))
                self.queue.push("point_us")
                log.info("the judge: a point for the %s at %.3f s (judged at %.3f s)",
                         s.technique, first, now_s)
