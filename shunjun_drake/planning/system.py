"""The StrikePlanner system: strike requests in, desired servo angles over time out."""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from shunjun_drake.errors import ConfigError, UnreachableTargetError
from shunjun_drake.geometry import ObstacleSet
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import surveyed_aim, try_plan_strike, warm_up
from shunjun_drake.planning.probability import (
    ProbabilityOptions,
    StrikeUncertainty,
    attach_probability,
    request_uncertainty,
)
from shunjun_drake.planning.strike import PlannerOptions, StrikePlan, StrikeRequest, Unreachable
from shunjun_drake.planning.waypoints import WaypointSet, load_waypoints
from shunjun_drake.robot import NUM_JOINTS

log = logging.getLogger(__name__)

#: How often the planner looks at its request and updates its state [s].
PERIOD_S = 0.01


@dataclass
class PlannerStatus:
    """What the planner last did (the `plan_figures` output)."""
    request_id: int = -1
    ok: bool = False
    message: str = "idle"
    plan: StrikePlan | None = None
    unreachable: Unreachable | None = None
    start_time_s: float = math.nan
    # (technique, side) -> the last strike posture planned for it [servo rad]: the IK's
    # first start next time.
    previous: dict = field(default_factory=dict)

    def __deepcopy__(self, memo):
        """A copy that shares the plan: plans are never changed once made, and Drake copies
        the planner's state at every update (a deep copy of a plan's trajectory each
        10 ms cost a tenth of the simulation's time)."""
        return dataclasses.replace(self, previous=dict(self.previous))


class StrikePlanner(LeafSystem):
    """Turns strike requests into desired servo angles over time.

    .. pydrake_system::

        name: StrikePlanner
        input_ports:
        - request
        - obstacles_A (optional)
        output_ports:
        - position
        - busy
        - contact_time
        - plan_figures

    ``request``: a StrikeRequest (abstract; unconnected, ``request_id`` <= 0 (the
    StrikeSelector's "nothing yet") or a repeated ``request_id`` does nothing). A
    new id while idle is planned at the next update; while busy it is ignored (and
    reported in ``plan_figures``).
    ``obstacles_A``: the newest ObstacleSet the camera gave, in A (CameraToArm's
    ``obstacles_A``); a plan keeps its swing clear of those boxes, and falls back to
    the model's opponent when the port is unconnected or the set is not measured.
    ``position``: desired servo angles [rad] (5); home when idle.
    ``busy``: 1 while a plan runs. ``contact_time``: the running (or last)
    plan's contact time in diagram time [s], NaN if none. ``plan_figures``:
    a PlannerStatus; with an ``uncertainty``, each plan's figures carry its
    ``hit_probability`` (probability.py). Outputs depend on state and time only, so
    ``station.position <- planner.position`` makes no algebraic loop.
    """

    def __init__(self, model: PlanningModel, *, waypoints: WaypointSet | None = None,
                 options: PlannerOptions | None = None, period_s: float = PERIOD_S,
                 parametrizer=None, warm: bool = True,
                 uncertainty: StrikeUncertainty | None = None,
                 probability_options: ProbabilityOptions | None = None):
        super().__init__()
        self._model = model
        # Each plan's hit probability (its figures' hit_probability) under this
        # uncertainty, the request's target covariance in place of its own; None: none.
        self._uncertainty = None if uncertainty is None else uncertainty.validate()
        self._probability_options = (probability_options or ProbabilityOptions()).validate()
        self._waypoints = waypoints or load_waypoints(robot=model.robot)
        if warm:   # the first plan's one-time costs now, not on the first strike
            warm_up(model, self._waypoints, options)
        self._options = options or PlannerOptions()
        self._parametrizer = parametrizer
        self._home = self._waypoints.home_posture
        self._request = self.DeclareAbstractInputPort("request", AbstractValue.Make(StrikeRequest()))
        self._obstacles = self.DeclareAbstractInputPort("obstacles_A",
                                                        AbstractValue.Make(ObstacleSet()))
        self._status = self.DeclareAbstractState(AbstractValue.Make(PlannerStatus()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        deps = {self.all_state_ticket(), self.time_ticket()}
        self.DeclareVectorOutputPort("position", NUM_JOINTS, self._calc_position,
                                     prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("busy", 1, self._calc_busy, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("contact_time", 1, self._calc_contact,
                                     prerequisites_of_calc=deps)
        self.DeclareAbstractOutputPort("plan_figures", lambda: AbstractValue.Make(PlannerStatus()),
                                       self._calc_figures,
                                       prerequisites_of_calc={self.all_state_ticket()})

    def _running(self, status: PlannerStatus, t: float) -> bool:
        return status.plan is not None and t < status.start_time_s + status.plan.duration_s

    def _update(self, context, state):
        if not self._request.HasValue(context):
            return EventStatus.DidNothing()
        request = self._request.Eval(context)
        status = context.get_abstract_state(int(self._status)).get_value()
        if request.request_id <= 0 or request.request_id == status.request_id:
            return EventStatus.DidNothing()      # no request yet, or this one is done
        t = context.get_time()
        if self._running(status, t):
            return EventStatus.DidNothing()
        previous = dict(status.previous)
        obstacles = (self._obstacles.Eval(context) if self._obstacles.HasValue(context)
                     else None)
        try:
            out = self._plan(context, request, previous, obstacles)
        except (ConfigError, UnreachableTargetError) as e:
            new = PlannerStatus(request.request_id, False, str(e), None, None, math.nan)
        else:
            if isinstance(out, Unreachable):
                log.warning("strike %d unreachable: %s", request.request_id, out.message)
                new = PlannerStatus(request.request_id, False, out.message, None, out, math.nan,
                                    previous)
            else:
                previous[(request.technique, out.side)] = out.postures_servo[-1]
                if self._uncertainty is not None:
                    attach_probability(self._model, out,
                                       request_uncertainty(self._uncertainty, request),
                                       self._probability_options)
                new = PlannerStatus(request.request_id, True, "planned", out, None, t, previous)
        state.get_mutable_abstract_state(int(self._status)).set_value(new)
        return EventStatus.Succeeded()

    def _plan(self, context, request: StrikeRequest, previous: dict, obstacles):
        """One plan of `request` (StrikePlan or Unreachable); planning/moving.py's planner
        aims at where a moving target will be instead."""
        request = surveyed_aim(self._model, request, self._options.survey_aim_m)
        return try_plan_strike(request, model=self._model, waypoints=self._waypoints,
                               previous=previous, parametrizer=self._parametrizer,
                               options=self._options, obstacles=obstacles)

    def _calc_position(self, context, output: BasicVector):
        status = context.get_abstract_state(int(self._status)).get_value()
        t = context.get_time()
        q = self._home
        if status.plan is not None and status.ok:
            tau = min(max(t - status.start_time_s, 0.0), status.plan.duration_s)
            q = status.plan.servo_angles(tau)
        output.SetFromVector(q)

    def _calc_busy(self, context, output: BasicVector):
        status = context.get_abstract_state(int(self._status)).get_value()
        output.SetFromVector([1.0 if self._running(status, context.get_time()) else 0.0])

    def _calc_contact(self, context, output: BasicVector):
        status = context.get_abstract_state(int(self._status)).get_value()
        value = (status.start_time_s + status.plan.contact_time_s) if status.plan else math.nan
        output.SetFromVector([value])

    def _calc_figures(self, context, output):
        output.set_value(context.get_abstract_state(int(self._status)).get_value())
