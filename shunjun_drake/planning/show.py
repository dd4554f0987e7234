"""Seeing a plan: q, qdot, qddot against the limits (PNG), and the tip path in Meshcat."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from pydrake.geometry import Rgba, Sphere
from pydrake.math import RigidTransform

from shunjun_drake.atomic import atomic_path
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.robot import JOINT_NAMES


def plot_plan(plan, robot, path) -> None:
    """Write a PNG of each joint's q, qdot and qddot over the plan, with its limits."""
    traj = plan.trajectory
    t = np.linspace(0.0, traj.end_time(), 800)
    rows = [traj.vector_values(t), traj.derivative(1).vector_values(t),
            traj.derivative(2).vector_values(t)]
    lims = [(robot.lower, robot.upper), (-robot.velocity_limit, robot.velocity_limit),
            (-robot.acceleration_limit, robot.acceleration_limit)]
    # A Figure of its own (no pyplot): no backend to choose, nothing global to close.
    fig = Figure(figsize=(16, 8))
    axes = fig.subplots(3, 5, sharex=True)
    for r, (vals, (lo, hi), unit) in enumerate(zip(rows, lims, ("rad", "rad/s", "rad/s^2"))):
        for j in range(5):
            ax = axes[r, j]
            ax.plot(t, vals[j])
            ax.axhline(lo[j], color="r", ls="--")
            ax.axhline(hi[j], color="r", ls="--")
            ax.axvline(plan.contact_time_s, color="g", ls=":")
            if r == 0:
                ax.set_title(JOINT_NAMES[j])
            if j == 0:
                ax.set_ylabel(unit)
    fig.suptitle(f"{plan.request.technique} from {plan.side}: contact at "
                 f"{plan.contact_time_s:.3f} s (green) at "
                 f"{plan.figures.get('contact_speed_m_s', 0.0):.2f} m/s, limits red")
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format=path.suffix[1:] or "png")


def show_plan(meshcat, model, plan, *, prefix: str = "planner") -> None:
    """Draw the planned tip path (A frame mapped to W) and a marker at the strike posture."""
    robot = model.robot
    t = np.linspace(0.0, plan.strike_time_s, 200)
    q = plan.trajectory.vector_values(t).T
    p, _ = forward_kinematics(q, robot.lengths3_m, robot.offsets)
    X_WA = model.X_WA
    tips_W = np.array([X_WA @ pt for pt in p[:, 5]]).T
    meshcat.SetLine(f"{prefix}/tip_path", tips_W, 2.0, Rgba(0.1, 0.6, 1.0, 1.0))
    ps, _ = forward_kinematics(plan.postures_servo[2], robot.lengths3_m, robot.offsets)
    for k, pt in enumerate(ps):
        meshcat.SetObject(f"{prefix}/strike/joint{k}", Sphere(0.008), Rgba(1, 0.5, 0, 1))
        meshcat.SetTransform(f"{prefix}/strike/joint{k}", RigidTransform(X_WA @ pt))
    meshcat.SetLine(f"{prefix}/strike/arm", np.array([X_WA @ pt for pt in ps]).T, 4.0,
                    Rgba(1, 0.5, 0, 1))
