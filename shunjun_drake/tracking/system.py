"""The TargetTracker system: CameraToArm's targets in, tracked targets and their tracks out."""

from __future__ import annotations

import copy
import dataclasses
import math

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from shunjun_drake.tracking.tracker import MultiTargetTracker, TrackerOptions


class _NoFrame:
    """The camera_frame port's model value: only ``time_s`` is read (the camera's frames)."""
    time_s = math.nan


@dataclasses.dataclass
class _TrackerState:
    tracker: MultiTargetTracker
    frame_time_s: float = -math.inf
    newest: tuple = ()      # the newest frame's detections (ArmTargets)

    def __deepcopy__(self, memo):
        """The same state: an update makes a new one (a copied tracker), never changes this
        one, and Drake copies the tracker's state at every update (every 10 ms: the deep
        copy of each track's history was a tenth of a tracked bout's time)."""
        return self


class TargetTracker(LeafSystem):
    """Tracks the targets across frames and says where each is now (tracking/tracker.py).

    .. pydrake_system::

        name: TargetTracker
        input_ports:
        - camera_frame
        - targets_A
        output_ports:
        - targets_A
        - tracks

    ``camera_frame``: the camera's newest frame (only its ``time_s``, diagram time,
    is read: the time the targets were seen). ``targets_A``: CameraToArm's list of
    ArmTarget for that frame. Every ``period_s`` a frame newer than the last is
    fused. ``targets_A`` (out): the newest frame's ArmTargets of the kinds with a
    confirmed track, each moved to where its track predicts it *now* (position and
    covariance), so that what the selector passes on is current, not a frame old.
    ``tracks``: dict kind -> the kind's best Track (its ``predict(t)`` gives a
    TargetPrediction for any time: the planner's contact).
    """

    def __init__(self, options: TrackerOptions | None = None, *, period_s: float = 0.01):
        super().__init__()
        self.options = (options or TrackerOptions()).validate()
        self._frame = self.DeclareAbstractInputPort("camera_frame", AbstractValue.Make(_NoFrame()))
        self._targets = self.DeclareAbstractInputPort("targets_A", AbstractValue.Make([]))
        self._state = self.DeclareAbstractState(AbstractValue.Make(
            _TrackerState(MultiTargetTracker(self.options))))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        deps = {self.all_state_ticket(), self.time_ticket()}
        self.DeclareAbstractOutputPort("targets_A", lambda: AbstractValue.Make([]),
                                       self._calc_targets, prerequisites_of_calc=deps)
        self.DeclareAbstractOutputPort("tracks", lambda: AbstractValue.Make({}),
                                       self._calc_tracks,
                                       prerequisites_of_calc={self.all_state_ticket()})

    def _update(self, context, state):
        if not self._frame.HasValue(context):
            return EventStatus.DidNothing()
        frame_time = float(self._frame.Eval(context).time_s)
        s = context.get_abstract_state(int(self._state)).get_value()
        if not math.isfinite(frame_time) or frame_time <= s.frame_time_s:
            return EventStatus.DidNothing()
        targets = tuple(self._targets.Eval(context)) if self._targets.HasValue(context) else ()
        tracker = copy.deepcopy(s.tracker)
        tracker.update(frame_time, targets)
        state.get_mutable_abstract_state(int(self._state)).set_value(
            _TrackerState(tracker, frame_time, targets))
        return EventStatus.Succeeded()

    def _calc_targets(self, context, output):
        s = context.get_abstract_state(int(self._state)).get_value()
        now = context.get_time()
        out = []
        for target in s.newest:
            track = s.tracker.best(target.kind)
            if track is None or track.last_seen_s < s.frame_time_s:
                continue    # not confirmed, or this detection started another track
            p = track.predict(now)
            out.append(dataclasses.replace(target, position_A=p.position_A,
                                           covariance_A=p.covariance_A))
        output.set_value(out)

    def _calc_tracks(self, context, output):
        tracker = context.get_abstract_state(int(self._state)).get_value().tracker
        tracks = {k: tracker.best(k) for k in tracker.kinds()}
        for track in tracks.values():
            track.sway()        # fitted once per frame, and carried by the copies
        output.set_value({k: copy.deepcopy(t) for k, t in tracks.items()})
