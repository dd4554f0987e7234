"""The RefereeSystem: はじめ / 待て / 止め (and the operator's relax and e-stop) gate the fight.

It sits between the StrikePlanner and the servos, and its ``enable`` gates the
StrikeSelector. Modes:

* ``waiting`` -- before はじめ: hold; the selector waits.
* ``fighting`` -- the planner's command passes through; the selector chooses.
* ``stopping`` -- 待て during a move: the servos brake to where the stop along
  the certified path would rest, on one command sent in the first tick and then
  kept (match/brake.py: their motion predicted with the planner's servo model and
  checked for the joint limits and collisions first; if it fails, the stepwise
  halt.stop_along), then ``halted`` (hold). ``待て free`` (and e-stop) go
  ``free`` (limp: the ICS free command) at once; ``relax`` stops, then frees.
* ``resuming`` -- はじめ after 待て: back along the aborted swing to chudan
  (or, after free, the straight joint path from where the arm was left), wait
  until the planner is idle, then ``fighting``.
* ``ending`` -- 止め: stop, back to chudan, then ``ended`` (free). The match
  clock's own end -- a side reaching the points that win (best of three: the
  hit judge's ``point_us`` in simulation and on hardware in the loop, the
  operator's key on hardware) or time up -- ends the match the same way;
  ``ended_by`` in the status says what ended it, and a 止め from source
  ``decision`` is kept among the commands.
* ``fault`` -- the servos latched a safe stop: hold; はじめ is refused until
  ``clear`` (and the servos report no safe stop any more).
* ``debug`` -- an operator's debug strike (``debug_men`` ...; in chudan, while
  waiting or halted): the request goes to the selector's ``debug`` input, which
  strikes that technique at the target it sees now; the planner's command
  passes until the strike is done, then the mode before it is back.

Every command, accepted or not, is kept in the status with its time and what
it did; 待て's are kept with when the command stopped changing.
"""

from __future__ import annotations

import copy
import logging
import math
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from shunjun_drake.match.brake import HoldMove, plan_brake
from shunjun_drake.match.clock import ClockRules, MatchClock
from shunjun_drake.match.commands import COMMANDS
from shunjun_drake.match.halt import PathMove, move_along, straight_path
from shunjun_drake.match.status import CommandRecord, HaltRecord, RefereeStatus
from shunjun_drake.planning.strike import StrikeRequest
from shunjun_drake.planning.system import PlannerStatus
from shunjun_drake.robot import NUM_JOINTS, RobotParams
from shunjun_drake.rules import TECHNIQUE_TARGET
from shunjun_drake.servo_status import ServoStatus

log = logging.getLogger(__name__)

FIGHTING = "fighting"
#: A debug strike (an operator's key) runs: the planner's command passes, the selector waits.
DEBUG = "debug"
#: Modes in which the arm moves on the planner's command.
PASSING = (FIGHTING, DEBUG)
#: How long a debug strike may wait for the planner to start it (its target unseen) [s].
DEBUG_WAIT_S = 1.0


class RefereeSystem(LeafSystem):
    """Gates the selector and the servo command by the referee's and the operator's commands.

    .. pydrake_system::

        name: RefereeSystem
        input_ports:
        - position
        - plan_figures
        - busy
        - servo_status
        - position_measured
        output_ports:
        - position
        - enable
        - free
        - halt
        - referee
        - debug

    ``position`` in: the planner's command [rad]; ``plan_figures``: its
    PlannerStatus (the running plan, to stop along it); ``busy``: its busy flag;
    ``servo_status`` (optional): a ServoStatus (a safe stop is a fault);
    ``position_measured`` (optional): where the servos are (resuming after free).
    ``position`` out: the command for the servos [rad]; ``enable``: 1 while the
    selector may choose; ``free``: 1 while the servos should be free (limp);
    ``halt``: 1 while ``position`` is a 待て's one brake command, held (the servo
    interface sends it at the end of this system's step, not at its next update);
    ``referee``: the RefereeStatus (mode, clock and score, every command).
    ``debug``: the operator's last debug strike, a StrikeRequest whose
    ``request_id`` grows by one per strike (its target is the selector's to find).

    Args:
        robot: the controller's limits (the stop's velocities and accelerations).
        home: chudan [rad].
        sources: objects with ``poll(now_s) -> list[RefereeCall]`` (commands.py).
        clock_rules: the match clock and score.
        period_s: how often commands are looked at [s] (the 待て's reaction time).
        model: the PlanningModel a 待て's brake is checked in for collisions (None:
            the joint limits only).
    """

    def __init__(self, robot: RobotParams, home, *, sources=(), clock_rules: ClockRules | None = None,
                 period_s: float = 0.005, model=None):
        super().__init__()
        self._robot, self._model = robot, model
        self._v = np.asarray(robot.velocity_limit_rad_s, float)
        self._a = np.asarray(robot.acceleration_limit_rad_s2, float)
        self._home = np.asarray(home, float)
        self.period_s = float(period_s)
        self._sources = list(sources)
        self._q_in = self.DeclareVectorInputPort("position", NUM_JOINTS)
        self._plan = self.DeclareAbstractInputPort("plan_figures",
                                                   AbstractValue.Make(PlannerStatus()))
        self._busy = self.DeclareVectorInputPort("busy", 1)
        self._servo = self.DeclareAbstractInputPort("servo_status", AbstractValue.Make(ServoStatus()))
        self._measured = self.DeclareVectorInputPort("position_measured", NUM_JOINTS)
        self._state = self.DeclareAbstractState(AbstractValue.Make(RefereeStatus(
            hold_q=list(self._home), clock=MatchClock(clock_rules or ClockRules()))))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("position", NUM_JOINTS, self._calc_position)
        deps = {self.all_state_ticket()}
        self.DeclareVectorOutputPort("enable", 1, self._calc_enable, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("free", 1, self._calc_free, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("halt", 1, self._calc_halt, prerequisites_of_calc=deps)
        self.DeclareAbstractOutputPort("referee", lambda: AbstractValue.Make(RefereeStatus()),
                                       lambda c, o: o.set_value(self._s(c)),
                                       prerequisites_of_calc=deps)
        self.DeclareAbstractOutputPort(
            "debug", lambda: AbstractValue.Make(StrikeRequest(request_id=0)),
            lambda c, o: o.set_value(self._s(c).debug), prerequisites_of_calc=deps)

    def add_source(self, source) -> None:
        self._sources.append(source)

    def quit_done(self, context) -> bool:
        """True once ``quit`` was asked and its safe stop is done (back in chudan, free):
        the program running the bout ends it (app/bout.py's play_bout)."""
        s = self._s(context)
        return s.mode == "ended" and any(c.command == "quit" for c in s.requests)

    def _s(self, context) -> RefereeStatus:
        return context.get_abstract_state(int(self._state)).get_value()

    # ------------------------------------------------------------ what is sent
    def _command(self, context, s: RefereeStatus) -> np.ndarray:
        t = context.get_time()
        if s.mode in PASSING and self._q_in.HasValue(context):
            return np.asarray(self._q_in.Eval(context), float)
        if s.move is not None:
            return s.move.q(t - s.move_start_s)
        return np.asarray(s.hold_q, float)

    def _calc_position(self, context, output: BasicVector):
        output.SetFromVector(self._command(context, self._s(context)))

    def _calc_enable(self, context, output: BasicVector):
        output.SetFromVector([1.0 if self._s(context).mode == FIGHTING else 0.0])

    def _calc_free(self, context, output: BasicVector):
        output.SetFromVector([1.0 if self._s(context).free else 0.0])

    def _calc_halt(self, context, output: BasicVector):
        output.SetFromVector([1.0 if isinstance(self._s(context).move, HoldMove) else 0.0])

    # ------------------------------------------------------------ the update
    def _running_plan(self, context, t):
        """(plan trajectory, its start time, contact τ, its target) of the planner's running
        plan, or None."""
        if not self._plan.HasValue(context):
            return None
        p = self._plan.Eval(context)
        if p is None or p.plan is None or not p.ok:
            return None
        if not 0.0 <= t - p.start_time_s < p.plan.duration_s:
            return None
        return (p.plan.trajectory, p.start_time_s, p.plan.contact_time_s,
                TECHNIQUE_TARGET.get(p.plan.request.technique))

    def _update(self, context, state):
        t = context.get_time()
        s = copy.deepcopy(self._s(context))
        changed = False
        # a move that has ended
        if s.move is not None and t - s.move_start_s >= s.move.duration_s:
            m = s.move
            s.hold_q, s.move = list(m.q(m.duration_s)), None
            s.held = (m.path, m.tau_end, s.held[2] if s.held else 0.0)
            changed = True
            self._after_move(context, s, t)
        if s.mode == "resuming" and s.move is None and not self._planner_busy(context):
            s.mode = FIGHTING
            changed = True
        if s.mode in PASSING:
            s.last_plan, s.held = self._running_plan(context, t) or (), ()
        if s.mode == DEBUG:
            changed = True
            if self._planner_busy(context):
                s.debug_started = True
            elif s.debug_started or t - s.debug_s > DEBUG_WAIT_S:
                if not s.debug_started:
                    log.warning("debug %s: no strike (is its target seen?)", s.debug.technique)
                s.mode = s.debug_from
        # a fault of the servos
        if self._servo.HasValue(context):
            status = self._servo.Eval(context)
            if status is not None and status.safe_stop and not s.fault:
                s.fault = status.last_error or status.mode
                self._halt(context, s, t, "fault")
                s.mode, s.then = ("stopping" if s.move else "fault"), "fault"
                changed = True
        for src in self._sources:
            for call in src.poll(t):
                self._handle(context, s, t, call)
                changed = True
        if s.clock.running and not s.clock.tick(t):
            self._decided(context, s, t)
            changed = True
        # when the command stopped changing after a halt
        for h in s.halts:
            if math.isnan(h.stopped_s) and s.move is None:
                h.stopped_s = t
                changed = True
        if changed:
            state.get_mutable_abstract_state(int(self._state)).set_value(s)
            return EventStatus.Succeeded()
        return EventStatus.DidNothing()

    def _planner_busy(self, context) -> bool:
        return self._busy.HasValue(context) and self._busy.Eval(context)[0] > 0.5

    def _after_move(self, context, s: RefereeStatus, t: float) -> None:
        if s.mode == "stopping":
            then, s.then = s.then or "halted", ""
            if then == "home":
                self._end(context, s, t)
            elif then == "resume":
                self._resume(context, s, t)
            else:
                s.mode = then
                if then == "free":
                    self._go_free(s, t)
        elif s.mode == "ending":
            s.mode = "ended"
            self._go_free(s, t)

    def _go_free(self, s: RefereeStatus, t: float) -> None:
        """Free from now; the newest halt records when."""
        if not s.free and s.halts and math.isnan(s.halts[-1].free_s):
            s.halts[-1].free_s = t
        s.free = True

    def _halt(self, context, s: RefereeStatus, t: float, why: str) -> None:
        """Stop where the arm is going: brake to the rest of the stop along the running
        plan or move (one command, or stepwise if that fails its check), else hold now."""
        q_now = self._command(context, s)
        record = HaltRecord(t)
        if s.mode in PASSING and s.last_plan:
            traj, start, contact, target = s.last_plan
            tau = t - start
            if 0.0 <= tau < traj.end_time():
                self._brake(s, t, record, traj, tau, 1.0, 1.0, target, contact)
                # Home again: back to the start before the contact, on to the end after it.
                s.held = (s.move.path, tau, 0.0 if tau < contact else traj.end_time())
        elif isinstance(s.move, HoldMove):
            record.during_move, record.stopped_s = True, t     # braking on its command already
        elif s.move is not None:
            u = t - s.move_start_s
            speed = float(s.move.sigma(u)[1][0])
            self._brake(s, t, record, s.move.path, float(s.move.tau(u)[0]), speed,
                        s.move.direction, None, math.inf)
        if not record.during_move:
            s.move, s.hold_q = None, list(q_now)
        s.halts.append(record)
        s.clock.halt(t)
        log.info("halt (%s) at %.3f s%s", why, t, "" if not record.during_move else
                 ", braking on one command" if not record.fallback else
                 ", stepwise along the path (the one command failed its check)")

    def _brake(self, s: RefereeStatus, t: float, record: HaltRecord, path, tau: float,
               speed: float, direction: float, target, contact_tau: float) -> None:
        """The servos brake to the along-path stop's rest on one command from now, checked
        (match/brake.py); if the check fails, the stepwise stop."""
        brake = plan_brake(path, tau, self._robot, speed=speed, direction=direction,
                           model=self._model, target=target, contact_tau=contact_tau)
        record.during_move, record.brake_s = True, brake.duration_s
        if brake.ok:
            s.move, record.stopped_s = brake.hold(), t
        else:
            s.move, record.fallback = brake.stop, True
            log.warning("待て at %.3f s: one brake command refused (%s); stopping stepwise "
                        "along the path", t, brake.reason)
        s.move_start_s = t

    def _handle(self, context, s: RefereeStatus, t: float, call) -> None:
        c = call.command
        accepted, note, decided = True, "", False
        if c not in COMMANDS:
            accepted, note = False, f"unknown command {c!r}: ignored"
        elif c == "mate_free" and s.mode != "ended":
            self._free_now(context, s, t, "待て free")
        elif c in ("mate", "mate_free", "relax"):
            free = c != "mate"
            if s.mode in ("halted", "free", "fault", "ended", "waiting") or (
                    s.mode == "stopping" and s.then != "resume"):
                note = "already halted"
                if free and not s.free and s.mode != "ended":
                    if s.mode == "stopping":
                        s.then = "free"
                    else:
                        s.mode = "free"
                        self._go_free(s, t)
                    note += "; going free"
                if s.mode == "waiting":
                    s.mode = "free" if free else "halted"
                    if free:
                        self._go_free(s, t)
            else:
                self._halt(context, s, t, c)
                then = "free" if free else "halted"
                s.mode, s.then = ("stopping", then) if s.move else (then, "")
                if s.mode == "free":
                    self._go_free(s, t)
        elif c == "estop":
            self._free_now(context, s, t, "e-stop")
        elif c == "hajime":
            accepted, note = self._hajime(context, s, t)
        elif c == "yame":
            accepted, note = self._handle_yame(context, s, t)
        elif c == "clear":
            status = self._servo.Eval(context) if self._servo.HasValue(context) else None
            if status is not None and status.safe_stop:
                accepted, note = False, f"the servos still report {status.mode}: fix the bus first"
            elif not s.fault:
                accepted, note = False, "no fault to clear"
            else:
                s.fault, s.mode = "", "halted" if s.mode == "fault" else s.mode
        elif c.startswith("debug_"):
            accepted, note = self._debug(context, s, t, c.removeprefix("debug_"))
        elif c.startswith(("point_", "foul_", "timeout_")):
            kind, side = c.split("_")
            try:
                getattr(s.clock, kind)(t, side)
            except ValueError as e:
                accepted, note = False, str(e)
            else:
                decided = s.clock.ended and s.mode not in ("ended", "ending") and not (
                    s.mode == "stopping" and s.then == "home")
        else:       # recalibrate, quit: for the program that runs the match
            if c == "quit":
                s.ended_by = s.ended_by or "quit"
                self._handle_yame(context, s, t)
            s.requests.append(call)
        s.commands.append(CommandRecord(t, c, call.source, accepted, note, s.mode,
                                        time.monotonic()))
        if decided:
            self._decided(context, s, t)
        if not accepted:
            log.warning("%s at %.3f s (%s): %s", c, t, call.source, note)

    def _free_now(self, context, s: RefereeStatus, t: float, why: str) -> None:
        """Every servo free (limp) from this tick: the ICS free command; a halt for the
        record (the arm is not braked: the servos stop driving)."""
        during = s.mode in PASSING + ("resuming", "stopping", "ending") and (
            s.move is not None or bool(self._running_plan(context, t)))
        if s.mode not in ("free",) or not s.free:
            s.halts.append(HaltRecord(t, t, during, t))
        s.hold_q, s.move, s.then = list(self._command(context, s)), None, ""
        s.clock.halt(t)
        s.mode, s.free = "free", True
        log.info("%s at %.3f s: every servo free", why, t)

    def _debug(self, context, s: RefereeStatus, t: float, technique: str) -> tuple[bool, str]:
        if s.mode not in ("waiting", "halted") or s.fault:
            return False, f"a debug strike is for a halted arm; now {s.mode} (待て first)"
        if np.max(np.abs(np.asarray(s.hold_q) - self._home)) > 1e-6:
            return False, "the arm is not in chudan: はじめ and 待て, or 止め, first"
        s.debug = StrikeRequest(technique=technique, request_id=s.debug.request_id + 1)
        s.debug_from, s.debug_s, s.debug_started, s.mode = s.mode, t, False, DEBUG
        return True, ""

    def _hajime(self, context, s: RefereeStatus, t: float) -> tuple[bool, str]:
        if s.fault:
            return False, f"halted by a fault ({s.fault}): press clear once it is fixed"
        if s.mode == "ended" or s.clock.ended:
            return False, "the match has ended"
        if s.mode in (FIGHTING, "resuming"):
            return True, "already fighting"
        if s.mode == DEBUG:
            return False, "a debug strike runs; はじめ once it is done"
        if s.mode == "stopping":
            s.then = "resume"
            return True, "resuming once stopped"
        s.clock.start(t)
        self._resume(context, s, t)
        return True, ""

    def _home_move(self, context, s: RefereeStatus) -> PathMove | None:
        """Back to chudan: along the path the arm rests on, or straight from where it is."""
        q = np.asarray(s.hold_q, float)
        if s.free and self._measured.HasValue(context):
            q = np.asarray(self._measured.Eval(context), float)
        if s.held and not s.free:
            path, tau, home_tau = s.held
            return move_along(path, tau, home_tau, self._v, self._a)
        if np.max(np.abs(q - self._home)) < 1e-6:
            return None
        path = straight_path(q, self._home, self._v)
        return move_along(path, 0.0, path.end_time(), self._v, self._a)

    def _resume(self, context, s: RefereeStatus, t: float) -> None:
        s.move = self._home_move(context, s)
        s.free, s.held, s.move_start_s, s.mode = False, (), t, "resuming"
        if s.move is not None:
            s.held = (s.move.path, s.move.tau0, s.move.tau_end)

    def _decided(self, context, s: RefereeStatus, t: float) -> None:
        """The clock ended the match (a side reached the points that win, or time is up):
        it ends as 止め does -- stop, back to chudan, then free; the selector strikes no
        more. Kept as a 止め from source ``decision``."""
        end = next((e for e in reversed(s.clock.events) if e.kind == "end"), None)
        why = end.detail if end is not None else "the match clock ended"
        s.ended_by = why
        log.info("the match is decided at %.3f s (%s): it ends as 止め", t, why)
        self._handle_yame(context, s, t)
        s.commands.append(CommandRecord(
            t, "yame", "decision", True,
            f"the match is decided ({why}): it ends as 止め (back to chudan, then free)",
            s.mode, time.monotonic()))

    def _handle_yame(self, context, s: RefereeStatus, t: float) -> tuple[bool, str]:
        if s.mode == "ended":
            return False, "the match has ended already"
        s.ended_by = s.ended_by or "止め"
        if s.mode in PASSING + ("resuming", "stopping"):
            self._halt(context, s, t, "yame")
        s.clock.end(t)
        if s.move is not None:                      # stop first, then back to chudan
            s.mode, s.then = "stopping", "home"
            return True, "stopping, then back to chudan"
        self._end(context, s, t)
        return True, ""

    def _end(self, context, s: RefereeStatus, t: float) -> None:
        s.move = self._home_move(context, s) if not s.free else None
        if s.move is not None:
            s.held = (s.move.path, s.move.tau0, s.move.tau_end)
            s.move_start_s, s.mode = t, "ending"
        else:
            s.mode = "ended"
            self._go_free(s, t)
