"""The simulated opponent's motion in the station: its profile drives its joints' PD actuators.

scene/motion.py builds the opponent on joints and samples its motion; here the
samples become a TrajectorySource ([q, v] of the four joints) on the plant's
desired-state port of the opponent (the PD actuators follow it), and the
station exports ``opponent_state`` (the joints' [q, v], 8) so that a bout can
record where the opponent really was (the tracker's error at contact).

On the real station in the loop (a geometry-only mirror with a ``!MirrorCamera``)
nothing is simulated: the same samples place the mirror's opponent directly
(:func:`opponent_motion_source`, then :class:`MirrorState` joins them with the
arm's measured state into the mirror plant's state), so the camera renders, and
the geometry judge sees, the opponent where the seeded profile has it.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem
from pydrake.systems.primitives import TrajectorySource

from shunjun_drake.scene.motion import OpponentMotion, motion_trajectory


def opponent_motion_source(builder, motion: OpponentMotion) -> TrajectorySource:
    """The opponent's joints' [q, v] (8) along `motion` over diagram time, in `builder`."""
    return builder.AddNamedSystem("opponent_motion", TrajectorySource(
        motion_trajectory(motion, motion.horizon_s), output_derivative_order=1,
        zero_derivatives_beyond_limits=True))


def add_opponent_motion(builder, plant, instance, motion: OpponentMotion) -> TrajectorySource:
    """Drive the opponent's joints along `motion` (plant finalized, in `builder`)."""
    source = opponent_motion_source(builder, motion)
    builder.Connect(source.get_output_port(), plant.get_desired_state_input_port(instance))
    builder.ExportOutput(plant.get_state_output_port(instance), "opponent_state")
    return source


class MirrorState(LeafSystem):
    """The mirror plant's whole state from its arm's and its opponent's.

    .. pydrake_system::

        name: MirrorState
        input_ports:
        - arm_state
        - opponent_state
        output_ports:
        - plant_state

    ``arm_state``: the arm's [q, v] (10, the plant's true angles); ``opponent_state``:
    the opponent's joints' [q, v] (8); ``plant_state``: the plant's [q, v] in its own
    order (what MultibodyPositionToGeometryPose reads).
    """

    def __init__(self, plant, arm, opponent):
        super().__init__()
        nq, nv = plant.num_positions(), plant.num_velocities()
        self._index = []
        for instance in (arm, opponent):
            q = plant.GetPositionsFromArray(instance, np.arange(nq, dtype=float))
            v = plant.GetVelocitiesFromArray(instance, np.arange(nv, dtype=float))
            self._index.append(np.concatenate([q, nq + v]).astype(int))
        self._n = nq + nv
        self.DeclareVectorInputPort("arm_state", len(self._index[0]))
        self.DeclareVectorInputPort("opponent_state", len(self._index[1]))
        self.DeclareVectorOutputPort("plant_state", self._n, self._calc)

    def _calc(self, context, output):
        x = np.zeros(self._n)
        for i, index in enumerate(self._index):
            x[index] = self.get_input_port(i).Eval(context)
        output.SetFromVector(x)
