"""The blow a thrust lands: the arm's effective mass at the contact, the peak contact
force a contact speed gives, and the contact speed that keeps it under the limit.

At the first touch the target stops the contact point along the blow's direction n
(through.strike_direction); the arm meets it with the effective mass
m = 1 / (n^T J M^-1 J^T n) (J: the contact point's translational Jacobian, M: the mass
matrix, the servos' reflected rotor inertia, RobotParams.rotor_inertia_kgm2, on its
diagonal; both Drake's, from the planning plant). A contact of stiffness k meeting a
mass m at speed v peaks at sqrt(k m) v; the servos, lagging the plan, meet it faster
than planned and press on (PlannerOptions.impact_speed_offset_m_s is added to v). The
model's two parameters bound the peaks of simulated thrusts (PlannerOptions).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable


def effective_mass_kg(model, q_true, from_tip_m: float, direction_A) -> float:
    """The arm's effective mass [kg] at the point of the shinai's axis `from_tip_m` from
    its tip, along the unit direction `direction_A` (in A), at the joint angles q_true."""
    plant = model.plant
    ctx = model.dynamics_context()
    plant.SetPositions(ctx, np.asarray(q_true, float))
    p_S = np.array([0.0, 0.0, model.robot.wrist_to_tip_m - from_tip_m])
    J = plant.CalcJacobianTranslationalVelocity(ctx, JacobianWrtVariable.kV, model.shinai_frame,
                                                p_S, model.arm_base_frame, model.arm_base_frame)
    Jn = np.asarray(direction_A, float) @ J
    return 1.0 / float(Jn @ np.linalg.solve(plant.CalcMassMatrix(ctx), Jn))


def impact_force_n(mass_kg: float, speed_m_s: float, options) -> float:
    """The peak contact force [N] of a thrust meeting its target at speed_m_s with the
    effective mass mass_kg (options: PlannerOptions' impact model)."""
    return (math.sqrt(options.impact_stiffness_n_m * mass_kg)
            * (speed_m_s + options.impact_speed_offset_m_s))


def impact_speed_cap(mass_kg: float, options) -> float:
    """The contact speed [m/s] at which impact_force_n is the force the plans keep to
    (options.contact_force_margin of max_contact_force_n); 0 when even a touch is more."""
    force = options.contact_force_margin * options.max_contact_force_n
    return max(0.0, force / math.sqrt(options.impact_stiffness_n_m * mass_kg)
               - options.impact_speed_offset_m_s)
