"""Striking a target that moves: aim at the plan's own time of contact, commit, or abort.

:class:`TrackingStrikePlanner` is the StrikePlanner with the tracker's
``tracks`` (tracking/system.py) as an input. For a request whose target kind is
tracked it aims where the track predicts the target at the plan's contact, and
that time depends on the aim: it plans at the target's position now, then again
at the prediction for the contact time found, until the contact time settles
(``settle_s``; at most ``iterations`` plans). Until the *commit point*
(``commit_before_contact_s`` before the planned contact) each update compares
the track's newest prediction for the contact time with the aim; a prediction
that moved more than ``abort_m`` while the target moves (``min_speed_m_s``)
aborts the strike (logged): the arm brakes along its path and retraces it home
(the path the plan checked), and the selector chooses again (a replan on the
newest frames). After the commit point
the strike is no longer changed, and so is a strike after ``max_aborts`` aborts
in a row (a target that keeps changing its mind is struck where it is predicted).
A strike whose prediction for the contact is uncertain by more than
``max_sigma_m`` while the opponent moves is not made (Unreachable, reason
"uncertain"): the selector chooses again on newer frames.

The opponent moves as a whole, not only the target struck: each plan is made
against the planning model's opponent moved by `opponent_shift_A` (the median of
the tracked targets' predicted displacement at the plan's contact from where the
model has them, rounded to ``shift_grid_m``: a cache of moved models, one per grid
cell, each a context change of the same plant (`PlanningModel.moved`, ~1 ms, plus
~10 ms of contexts and IK programs at its first plan), not a new plant) and
against the camera's obstacles moved by the tracks' predicted displacement from
their frame to the contact (`shifted_obstacles`). Without it a swing is checked
against the opponent where it stood at the survey: aims a sway of a few cm took
behind its stale body are refused, and swings planned past it
meet the body where it has moved to. And the opponent does not stand at its
contact placement throughout: the path checks follow it along its predicted path
(`opponent_path`: every sample of the wind-up, the follow-through and the way home
against the opponent where the tracks have it then). Without that, a men swing clear
of the opponent's shinai at the contact met it 0.22 s before, where the opponent then
stood 18 mm nearer, and another met it on the way home, 0.5 s after its contact
(member 2 at 10 cm/s).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.config import check, spec
from shunjun_drake.errors import ConfigError
from shunjun_drake.geometry import ObstacleSet
from shunjun_drake.planning.opponent_path import OpponentPath
from shunjun_drake.planning.planner import try_plan_strike
from shunjun_drake.planning.strike import StrikePlan, Unreachable
from shunjun_drake.planning.system import PlannerStatus, StrikePlanner
from shunjun_drake.rules import TECHNIQUE_TARGET

log = logging.getLogger(__name__)


@dataclass
class LeadOptions:
    """How a moving target is aimed at, committed to and given up (SI units)."""
    # Plans per strike at most while the contact time settles, and how still it must be [s].
    iterations: int = field(default=4, metadata=spec(1, 20))
    settle_s: float = field(default=0.005, metadata=spec(1e-4, 0.1, "s"))
    # The commit point: this long before the planned contact [s].
    commit_before_contact_s: float = field(default=0.12, metadata=spec(0.0, 2.0, "s"))
    # Abort before the commit point when the prediction for the contact moved this far [m].
    abort_m: float = field(default=0.03, metadata=spec(0.001, 0.5, "m"))
    # ... and only while the target moves at least this fast: a still target whose centre
    # jumps is a detection glitch (our own arm hiding part of it mid-swing), not a change
    # of course [m/s].
    min_speed_m_s: float = field(default=0.03, metadata=spec(0.0, 1.0, "m/s"))
    # After this many aborts in a row the next strike is not aborted (a target that keeps
    # changing its mind is struck where it is predicted, not chased forever).
    max_aborts: int = field(default=2, metadata=spec(0, 100))
    # An aborted swing brakes along its path in this time, then retraces it [s].
    brake_s: float = field(default=0.08, metadata=spec(0.01, 1.0, "s"))
    # Plans are made against the model's opponent moved with the tracked targets
    # (opponent_shift_A), rounded to this grid (0: not moved) [m] (its rounding, up to
    # half a cell each axis, is lost from the path check's ~1 mm clearance: a 1 cm grid
    # left a body swayed 4 mm where the model had not moved, and a do strike met it)...
    shift_grid_m: float = field(default=0.002, metadata=spec(0.0, 0.1, "m"))
    # ... with at most this many moved models kept.
    shift_cache: int = field(default=32, metadata=spec(1, 1000))
    # A strike is not made at a prediction for its contact less certain than this (its
    # largest standard deviation) while the opponent moves (a track predicted at least
    # min_speed_m_s at the contact): a track no sway explains, on its Kalman filter
    # through a sway's turn, under-leads by cm (member 2's kote: 28 mm, sigma 12 cm, a
    # foul on its tsuba) [m].
    max_sigma_m: float = field(default=0.03, metadata=spec(0.001, 1.0, "m"))
    # The path checks follow the opponent where the tracks predict it over the whole
    # plan (planning/opponent_path.py: in the wind-up, the follow-through, the way
    # home), sampled this often over this long from the plan's start [s] (linear between:
    # a 0.2 m/s sway's curve departs from its chord by < 0.1 mm at 40 ms).
    path_step_s: float = field(default=0.04, metadata=spec(0.005, 0.5, "s"))
    path_horizon_s: float = field(default=3.0, metadata=spec(0.0, 20.0, "s"))
    # An opponent that stands where it was surveyed (no track moving, now or at the
    # contact, and the tracks' median within this of the survey's centres) is aimed at
    # the survey's centre of the target, not its track: a partial view (our arm before
    # the target) biases a track (member 3's still do tracked 15 mm off, and a do strike
    # met it with the shaft, 10 cm from the tip); an opponent that has moved, even one
    # at a sway's turn, is aimed at its track (its median shift is not the target's
    # when the sway turns it: a men aimed so at a turn was 24 mm off) [m].
    survey_aim_m: float = field(default=0.01, metadata=spec(0.0, 0.5, "m"))

    def validate(self) -> "LeadOptions":
        check(self, "lead options")
        if self.brake_s / 2 > self.commit_before_contact_s and self.commit_before_contact_s > 0:
            raise ConfigError(f"brake_s {self.brake_s} s: an aborted swing goes on brake_s / 2 "
                             f"along its path, past the commit point "
                             f"({self.commit_before_contact_s} s before contact)")
        return self


def retrace(plan: StrikePlan, tau_s: float, brake_s: float, dt_s: float = 0.004):
    """The plan's path from tau_s braked to rest in brake_s (going on brake_s / 2), then
    back along it to home (the plan's start, at rest): (trajectory, duration [s])."""
    b = brake_s
    back = tau_s + b / 2
    total = 2 * b + tau_s
    times = np.arange(0.0, total + dt_s, dt_s)
    s = np.where(times < b, tau_s + times - times ** 2 / (2 * b),
                 np.where(times < 2 * b, back - (times - b) ** 2 / (2 * b),
                          tau_s - (times - 2 * b)))
    s = np.clip(s, 0.0, plan.duration_s)
    q = np.column_stack([plan.trajectory.value(float(v)).ravel() for v in s])
    return PiecewisePolynomial.FirstOrderHold(times, q), float(times[-1])


def opponent_shift_A(model, predictions) -> np.ndarray:
    """The translation [m] in A that takes the model's opponent to where the tracked
    targets are predicted: the median over `predictions` (TargetPredictions, or a dict of
    them), axis by axis, of each one's position less the model's centre of its target.
    The median, not the mean (the least squares translation): one target's track can
    stand off the survey's centre of it while the opponent stands still (a kote partly
    hidden: member 3's kote detections stood 11 mm off its surveyed centre, and with
    the mean its still opponent's plans were made 14 mm from it, a 1 cm cell in two
    axes). Zero without a
    prediction of a target the model has, or without an opponent in the model."""
    if isinstance(predictions, dict):
        predictions = list(predictions.values())
    if model.opponent is None:
        return np.zeros(3)
    deltas = [np.asarray(p.position_A, float) - model.target_centre_O_to_A(p.kind)
              for p in predictions if p.kind in model.shapes]
    return np.median(deltas, axis=0) if deltas else np.zeros(3)


def rounded_shift(shift_A, grid_m: float) -> tuple:
    """`shift_A` on the grid (a cache key: integer multiples of grid_m); () for no grid."""
    if grid_m <= 0:
        return ()
    return tuple(int(round(float(v) / grid_m)) for v in shift_A)


def shifted_obstacles(obstacles: ObstacleSet | None, shift_A) -> ObstacleSet | None:
    """`obstacles` (in A) translated by `shift_A` [m] (None stays None)."""
    if obstacles is None or not obstacles.boxes:
        return obstacles
    moved = obstacles.mapped(np.eye(3), np.asarray(shift_A, float), obstacles.frame)
    moved.figures["shifted_m"] = [float(v) for v in shift_A]
    return moved


def opponent_path(model, tracks: dict, start_s: float, shift_A, lead: LeadOptions
                  ) -> OpponentPath | None:
    """The opponent's predicted path over a plan that starts at start_s [s]: at plan
    times 0, path_step_s, ... up to path_horizon_s, `opponent_shift_A` of the tracks'
    predictions then, less shift_A (where the plan's model has it). None when the
    opponent stays within one shift_grid_m cell of it (a still opponent is checked
    where the model has it, as before)."""
    tracks = [tr for tr in tracks.values() if tr is not None]
    if not tracks or model.opponent is None:
        return None
    times = np.arange(0.0, lead.path_horizon_s + lead.path_step_s / 2, lead.path_step_s)
    shifts = np.array([opponent_shift_A(model, [tr.predict(start_s + float(tau))
                                                for tr in tracks]) for tau in times])
    shifts -= np.asarray(shift_A, float)
    if np.linalg.norm(shifts.max(axis=0) - shifts.min(axis=0)) < max(lead.shift_grid_m, 1e-6):
        return None
    return OpponentPath(times, shifts)


class TrackingStrikePlanner(StrikePlanner):
    """A StrikePlanner that aims at the tracked target's position at contact.

    .. pydrake_system::

        name: TrackingStrikePlanner
        input_ports:
        - request
        - obstacles_A (optional)
        - tracks (optional)
        output_ports:
        - position
        - busy
        - contact_time
        - plan_figures

    ``tracks``: the TargetTracker's dict kind -> Track. Unconnected, or a kind
    without a track, plans as the StrikePlanner does. A plan's figures hold
    ``lead`` (the iterations, each contact time, the aim, the frame it came from)
    and, for an aborted strike, ``aborted`` (when, how far the prediction moved).
    The other ports: StrikePlanner's.
    """

    def __init__(self, model, *, lead: LeadOptions | None = None, **kwargs):
        super().__init__(model, **kwargs)
        self.lead = (lead or LeadOptions()).validate()
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make({}))
        self._aborts = self.DeclareDiscreteState(1)     # aborts in a row
        self._moved = OrderedDict()                      # rounded shift -> moved model

    def _moved_model(self, shift_A):
        """(the model with its opponent moved by shift_A on the grid, the shift used)."""
        key = rounded_shift(shift_A, self.lead.shift_grid_m)
        if not key or not any(key) or self._model.opponent is None:
            return self._model, np.zeros(3)
        if key not in self._moved:
            self._moved[key] = self._model.moved(np.asarray(key) * self.lead.shift_grid_m)
            while len(self._moved) > self.lead.shift_cache:
                self._moved.popitem(last=False)
        self._moved.move_to_end(key)
        return self._moved[key], np.asarray(key, float) * self.lead.shift_grid_m

    def _moving(self, tracks: dict, time_s: float) -> bool:
        """Whether any track is predicted to move at least min_speed_m_s at time_s."""
        return max((float(np.linalg.norm(tr.predict(time_s).velocity_A))
                    for tr in tracks.values() if tr is not None),
                   default=0.0) >= self.lead.min_speed_m_s

    def _all_tracks(self, context) -> dict:
        return dict(self._tracks.Eval(context)) if self._tracks.HasValue(context) else {}

    def _track(self, context, technique: str):
        if not self._tracks.HasValue(context):
            return None
        return self._tracks.Eval(context).get(TECHNIQUE_TARGET.get(technique))

    def _plan(self, context, request, previous, obstacles):
        track = self._track(context, request.technique)
        if track is None:
            return super()._plan(context, request, previous, obstacles)
        t = context.get_time()
        tracks = self._all_tracks(context)
        seen_at = (obstacles.time_s if obstacles is not None and math.isfinite(obstacles.time_s)
                   else float(track.last_seen_s))
        at = t
        contacts, out, shift = [], None, np.zeros(3)
        still_now = not self._moving(tracks, t)
        for _ in range(self.lead.iterations):
            aim = track.predict(at).position_A
            model, shift = self._moved_model(opponent_shift_A(
                self._model, [tr.predict(at) for tr in tracks.values()]))
            if (still_now and track.kind in model.shapes
                    and np.linalg.norm(shift) <= self.lead.survey_aim_m
                    and not self._moving(tracks, at)):
                aim = model.target_centre_O_to_A(track.kind)   # see survey_aim_m
            # The boxes from their frame to where the model's opponent stands, and both
            # along the opponent's predicted path over the plan -- from the second plan
            # on: the first aims where the target is now, only to find a contact time
            # (against an opponent moving on from there, its aim is not one to check).
            seen = shifted_obstacles(obstacles, shift - opponent_shift_A(
                self._model, [tr.predict(seen_at) for tr in tracks.values()]))
            path = (opponent_path(self._model, tracks, t, shift, self.lead)
                    if contacts or self.lead.iterations == 1 else None)
            out = try_plan_strike(dataclasses.replace(request, target_A=[float(v) for v in aim]),
                                  model=model, waypoints=self._waypoints,
                                  previous=previous, parametrizer=self._parametrizer,
                                  options=self._options, obstacles=seen, opponent_path=path)
            if not isinstance(out, StrikePlan):
                return out
            contacts.append(out.contact_time_s)
            settled = len(contacts) > 1 and abs(contacts[-1] - contacts[-2]) <= self.lead.settle_s
            if settled:
                break
            at = t + out.contact_time_s
        prediction = track.predict(t + out.contact_time_s)
        moving = self._moving(tracks, t + out.contact_time_s)
        if moving and prediction.sigma_m > self.lead.max_sigma_m:
            return Unreachable(
                out.request, "uncertain",
                f"cannot strike {request.technique}: the {track.kind}'s prediction for the "
                f"contact is uncertain by {prediction.sigma_m * 1e3:.0f} mm (more than "
                f"{self.lead.max_sigma_m * 1e3:.0f}) while the opponent moves")
        out.figures["lead"] = {
            "opponent_shift_A": [float(v) for v in shift],
            "iterations": len(contacts), "contact_times_s": [round(c, 4) for c in contacts],
            "aim_A": [float(v) for v in out.request.target_A],
            "predicted_at_contact_A": [float(v) for v in prediction.position_A],
            "sigma_at_contact_m": prediction.sigma_m,
            "velocity_A": [float(v) for v in prediction.velocity_A],
            "frame_time_s": float(track.last_seen_s), "planned_at_s": t,
            "contact_at_s": t + out.contact_time_s}
        return out

    def _update(self, context, state):
        status: PlannerStatus = context.get_abstract_state(int(self._status)).get_value()
        t = context.get_time()
        plan = status.plan
        if not (self._running(status, t) and status.ok and "lead" in plan.figures
                and "aborted" not in plan.figures):
            result = super()._update(context, state)
            new = state.get_abstract_state(int(self._status)).get_value()
            if (new.request_id != status.request_id and new.plan is not None
                    and "lead" in new.plan.figures):
                # A new strike: abortable unless max_aborts came in a row before it.
                aborted = plan is not None and "aborted" in plan.figures
                aborts = context.get_discrete_state(self._aborts).value()[0] if aborted else 0
                abortable = aborts < self.lead.max_aborts
                new.plan.figures["lead"]["abortable"] = abortable
                state.get_mutable_discrete_state(self._aborts).set_value(
                    [aborts if abortable else 0.0])
            return result
        if not plan.figures["lead"].get("abortable", True):
            return EventStatus.DidNothing()
        contact_at = status.start_time_s + plan.contact_time_s
        if t >= contact_at - self.lead.commit_before_contact_s:
            return EventStatus.DidNothing()          # committed: the strike is not changed
        track = self._track(context, plan.request.technique)
        if track is None:
            return EventStatus.DidNothing()
        moved = float(np.linalg.norm(track.predict(contact_at).position_A
                                     - np.asarray(plan.request.target_A)))
        speed = float(np.linalg.norm(track.predict(t).velocity_A))
        if moved <= self.lead.abort_m or speed < self.lead.min_speed_m_s:
            return EventStatus.DidNothing()
        log.warning("strike %d (%s) aborted at t=%.3f s, %.0f ms before its contact: the "
                    "prediction for the contact moved %.1f mm (more than %.1f): braking and "
                    "retracing home, then choosing again", status.request_id,
                    plan.request.technique, t, (contact_at - t) * 1e3, moved * 1e3,
                    self.lead.abort_m * 1e3)
        trajectory, duration = retrace(plan, t - status.start_time_s, self.lead.brake_s)
        figures = dict(plan.figures, aborted={"at_s": t, "moved_m": moved,
                                              "before_contact_s": contact_at - t})
        back = dataclasses.replace(plan, trajectory=trajectory, duration_s=duration,
                                   contact_time_s=math.nan, strike_time_s=math.nan,
                                   figures=figures)
        state.get_mutable_abstract_state(int(self._status)).set_value(
            dataclasses.replace(status, plan=back, start_time_s=t, message="aborted"))
        aborts = context.get_discrete_state(self._aborts).value()[0]
        state.get_mutable_discrete_state(self._aborts).set_value([aborts + 1])
        return EventStatus.Succeeded()
