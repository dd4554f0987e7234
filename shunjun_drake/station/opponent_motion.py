"""The simulated opponent's motion in the station: its profile drives its joints' PD actuators.

scene/motion.py builds the opponent on joints and samples its motion; here the
samples become a TrajectorySource ([q, v] of the four joints) on the plant's
desired-state port of the opponent (the PD actuators follow it), and the
station exports ``opponent_state`` (the joints' [q, v], 8) so that a bout can
record where the opponent really was (the tracker's error at contact).
"""

from __future__ import annotations

from pydrake.systems.primitives import TrajectorySource

from shunjun_drake.scene.motion import OpponentMotion, motion_trajectory


def add_opponent_motion(builder, plant, instance, motion: OpponentMotion) -> TrajectorySource:
    """Drive the opponent's joints along `motion` (plant finalized, in `builder`)."""
    source = builder.AddNamedSystem("opponent_motion", TrajectorySource(
        motion_trajectory(motion, motion.horizon_s), output_derivative_order=1,
        zero_derivatives_beyond_limits=True))
    builder.Connect(source.get_output_port(), plant.get_desired_state_input_port(instance))
    builder.ExportOutput(plant.get_state_output_port(instance), "opponent_state")
    return source
