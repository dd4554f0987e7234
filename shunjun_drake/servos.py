"""SimServoInterface: KONDO-style position servos standing in for the real ones.

A KONDO servo takes a target angle, acts on it after a response delay, and
runs toward it at its own speed limit, holding it with a stiff position loop.
Here each servo is a rate-limited setpoint (at most the joint's velocity limit,
accelerating at most at its own acceleration) that follows the command a
number of periods late (the delay, rounded to whole periods), tracked by the
plant's PD actuators (effort-limited, evaluated implicitly inside the discrete
plant).
The servo works in its *own* angle: the true robot's zero offsets sit inside
it (true = servo + offset), so the commanded angle is not the true angle until
the controller is calibrated -- as on the real robot.

The ports are the contract the ICS hardware interface keeps too.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from shunjun_drake.errors import JointLimitError
from shunjun_drake.robot import NUM_JOINTS, RobotParams
from shunjun_drake.servo_status import ServoStatus

#: ICS resolution: 8000 counts over 270 degrees (ics-protocol.md section 4).
ICS_COUNTS_PER_RAD = 8000.0 / math.radians(270.0)


def servo_setpoint_step(target, setpoint, rate, vmax, amax, dt):
    """One step of a servo's time-optimal approach to its target, per joint.

    Runs at up to vmax, changes speed by at most amax*dt, and brakes so as to
    stop on the target (the speed is capped by sqrt(2 a |error|)). Returns the
    new (setpoint, rate) as lists.
    """
    sp_out, v_out = [], []
    for q, sp, v, vm, am in zip(target, setpoint, rate, vmax, amax):
        e = q - sp
        goal = math.copysign(min(vm, math.sqrt(2.0 * am * abs(e))), e) if e else 0.0
        dv = am * dt
        v_new = v + min(max(goal - v, -dv), dv)
        step = v_new * dt
        if abs(e) <= abs(step) + 1e-12:
            sp_out.append(q)
            v_out.append(0.0)
        else:
            sp_out.append(sp + step)
            v_out.append(v_new)
    return sp_out, v_out


class SimServoInterface(LeafSystem):
    """Five simulated KONDO servos driving a MultibodyPlant.

    .. pydrake_system::

        name: SimServoInterface
        input_ports:
        - position
        - plant_state
        - free
        - halt
        output_ports:
        - desired_state
        - feedforward_torque
        - position_commanded
        - position_measured
        - state_estimated
        - status

    ``position``: servo angles [rad] (5). NaN or out-of-limit commands are
    refused: the last good command is held and the refusal counted in
    ``status``. ``plant_state``: the arm's true [q, v] (10) from the plant.
    ``free`` (1, optional): while above 0.5 the servos are limp, as the ICS free
    command leaves them: the setpoint follows the arm (the PD actuators only damp
    its motion) and the command becomes where the arm is, so the servo resumes
    from there; ``status.mode`` is "free".
    ``halt`` (1, optional): the referee's 待て brake, as the ICS interface takes it
    (its own update would send the brake only after a camera frame rendered in
    between, tens of ms of wall-clock time on the bus). These servos take every
    command at their next period of simulated time, which no event in between
    delays, so they read nothing from it: it is there so that the same diagram runs
    on either station.
    ``desired_state``: [q, v] (10) for the plant's PD actuators (true angles);
    ``feedforward_torque``: the servo's acceleration feed-forward (5) [N m].
    ``position_commanded``: the accepted command (5). ``position_measured``:
    servo angles read back, quantised to ICS counts (5). ``state_estimated``:
    [position_measured, v] (10). ``status``: a ServoStatus.
    """

    def __init__(self, true_robot: RobotParams, controller_limits: RobotParams | None = None, *,
                 period_s: float = 1e-3, initial_position_rad=None, quantize: bool = True,
                 acceleration_rad_s2=None, inertia_kgm2=None, delay_s=None):
        super().__init__()
        self._true = true_robot
        # Limits that the command is checked against: the controller's robot
        # (its YAML is what the user wrote), defaulting to the true robot.
        self._limits = controller_limits or true_robot
        self._offsets = true_robot.offsets
        self._vmax = true_robot.velocity_limit
        # The servo's own acceleration (servos.md section 3 estimates); None = instant.
        self._amax = (np.full(NUM_JOINTS, np.inf) if acceleration_rad_s2 is None
                      else np.asarray(acceleration_rad_s2, float))
        # Inertia each servo assumes for its acceleration feed-forward [kg m^2].
        self._inertia = (np.zeros(NUM_JOINTS) if inertia_kgm2 is None
                         else np.asarray(inertia_kgm2, float))
        self._lo, self._hi = self._limits.lower, self._limits.upper
        self._lo_list, self._hi_list = self._lo.tolist(), self._hi.tolist()
        self._vmax_list, self._amax_list = self._vmax.tolist(), self._amax.tolist()
        self._dt = period_s
        # Response delay per joint in whole periods; the state keeps the last max of them.
        self._lag = ([0] * NUM_JOINTS if delay_s is None else
                     [int(round(d / period_s)) for d in np.asarray(delay_s, float)])
        self._history = max(self._lag)
        self._quantize = quantize
        q0 = np.zeros(NUM_JOINTS) if initial_position_rad is None else np.asarray(
            initial_position_rad, float)
        self._limits.check_command(q0, "initial_position_rad")
        # Discrete state: [command (5), setpoint (5), setpoint rate (5), rejected count,
        # the last refused command (5), setpoint acceleration (5), the commands of the
        # last self._history periods, newest first (5 each)] -- the status words a
        # refusal from the stored command.
        x0 = np.concatenate([q0, q0, np.zeros(NUM_JOINTS), [0.0], np.zeros(2 * NUM_JOINTS),
                             np.tile(q0, self._history)])
        self._state = self.DeclareDiscreteState(x0)
        self._position = self.DeclareVectorInputPort("position", NUM_JOINTS)
        self._plant_state = self.DeclareVectorInputPort("plant_state", 2 * NUM_JOINTS)
        self._free = self.DeclareVectorInputPort("free", 1)
        self.DeclareVectorInputPort("halt", 1)   # the ICS interface's (see above)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        state_only = {self.all_state_ticket()}
        self.DeclareVectorOutputPort("desired_state", 2 * NUM_JOINTS, self._calc_desired,
                                     prerequisites_of_calc=state_only)
        self.DeclareVectorOutputPort("feedforward_torque", NUM_JOINTS, self._calc_feedforward,
                                     prerequisites_of_calc=state_only)
        self.DeclareVectorOutputPort("position_commanded", NUM_JOINTS, self._calc_commanded,
                                     prerequisites_of_calc=state_only)
        plant_only = {self._plant_state.ticket()}
        self.DeclareVectorOutputPort("position_measured", NUM_JOINTS, self._calc_measured,
                                     prerequisites_of_calc=plant_only)
        self.DeclareVectorOutputPort("state_estimated", 2 * NUM_JOINTS, self._calc_estimated,
                                     prerequisites_of_calc=plant_only)
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(ServoStatus()),
                                       self._calc_status,
                                       prerequisites_of_calc={self.all_state_ticket(),
                                                              self._free.ticket()})

    # ------------------------------------------------------------------
    def set_position(self, context, q_servo) -> None:
        """Put command and setpoint at q_servo (servo angles) in this system's context."""
        q = np.asarray(q_servo, float)
        self._limits.check_command(q, "set_position")
        x = context.get_mutable_discrete_state(self._state).get_mutable_value()
        x[:NUM_JOINTS] = q
        x[NUM_JOINTS:2 * NUM_JOINTS] = q
        x[2 * NUM_JOINTS:3 * NUM_JOINTS] = 0.0
        x[5 * NUM_JOINTS + 1:] = np.tile(q, self._history)

    def true_position(self, q_servo) -> np.ndarray:
        """The true joint angles a servo angle corresponds to."""
        return np.asarray(q_servo, float) + self._offsets

    # ------------------------------------------------------------------
    def _update(self, context, discrete_state):
        # Plain floats: for five joints per 2 ms step this is several times
        # faster than numpy, and it runs every plant step.
        n = NUM_JOINTS
        x = context.get_discrete_state(self._state).value().tolist()
        cmd = x[:n]
        if self._free.HasValue(context) and self._free.Eval(context)[0] > 0.5:
            q = (self._plant_state.Eval(context)[:n] - self._offsets).tolist()
            discrete_state.set_value(int(self._state), q + q + [0.0] * n + x[3 * n:4 * n + 1]
                                     + [0.0] * n)
            return EventStatus.Succeeded()
        if self._position.HasValue(context):
            q_in = self._position.Eval(context).tolist()
            # NaN fails every comparison, so it is refused too.
            if all(lo <= q <= hi for q, lo, hi in zip(q_in, self._lo_list, self._hi_list)):
                cmd = q_in
            else:
                x[3 * n] += 1
                x[3 * n + 1:4 * n + 1] = q_in
        target = cmd
        history = []
        if self._history:
            history = x[:n] + x[5 * n + 1:5 * n + 1 + n * (self._history - 1)]
            target = [cmd[j] if k == 0 else history[(k - 1) * n + j]
                      for j, k in enumerate(self._lag)]
        sp, v = servo_setpoint_step(target, x[n:2 * n], x[2 * n:3 * n], self._vmax_list,
                                    self._amax_list, self._dt)
        dt = self._dt
        acc = [(vn - vo) / dt for vn, vo in zip(v, x[2 * n:3 * n])]
        discrete_state.set_value(int(self._state),
                                 cmd + sp + v + x[3 * n:4 * n + 1] + acc + history)
        return EventStatus.Succeeded()

    def _calc_desired(self, context, output: BasicVector):
        x = context.get_discrete_state(self._state).value()
        n = NUM_JOINTS
        output.SetFromVector(np.concatenate([x[n:2 * n] + self._offsets, x[2 * n:3 * n]]))

    def _calc_feedforward(self, context, output: BasicVector):
        x = context.get_discrete_state(self._state).value()
        output.SetFromVector(self._inertia * x[4 * NUM_JOINTS + 1:5 * NUM_JOINTS + 1])

    def _calc_commanded(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state).value()[:NUM_JOINTS])

    def _measured(self, context) -> np.ndarray:
        q = self._plant_state.Eval(context)[:NUM_JOINTS] - self._offsets
        if self._quantize:
            q = np.round(q * ICS_COUNTS_PER_RAD) / ICS_COUNTS_PER_RAD
        return q

    def _calc_measured(self, context, output: BasicVector):
        output.SetFromVector(self._measured(context))

    def _calc_estimated(self, context, output: BasicVector):
        v = self._plant_state.Eval(context)[NUM_JOINTS:]
        output.SetFromVector(np.concatenate([self._measured(context), v]))

    def _calc_status(self, context, output):
        x = context.get_discrete_state(self._state).value()
        rejected = int(x[3 * NUM_JOINTS])
        error = ""
        if rejected:
            try:
                self._limits.check_command(x[3 * NUM_JOINTS + 1:4 * NUM_JOINTS + 1],
                                           "servo command")
            except JointLimitError as e:
                error = f"{e} (the last good command is held)"
        free = self._free.HasValue(context) and self._free.Eval(context)[0] > 0.5
        output.set_value(ServoStatus(backend="sim", mode="free" if free else "running",
                                     rejected_commands=rejected, last_error=error))
