"""`shunjun plan`: plan one strike at the opponent's target and show it."""

from __future__ import annotations

import argparse
import json
import logging

from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder

from shunjun_drake import scene
from shunjun_drake.cli.options import ROBOT, Number, OutputFile, add_contact_speed, add_force
from shunjun_drake.planning.techniques import SIDES
from shunjun_drake.robot import resolve_robot
from shunjun_drake.rules import TECHNIQUE_TARGET, TECHNIQUES
from shunjun_drake.scene.placement import add_scene
from shunjun_drake.visualization import frame_scene, save_page

log = logging.getLogger(__name__)


def add_subparser(subparsers, name: str, help: str) -> None:
    p = subparsers.add_parser(name, help=help, description=(
        "Plan a strike at the default opponent's target (IK, wind-up, toppra timing, checks)."))
    p.add_argument("--technique", default="men", choices=list(TECHNIQUES))
    p.add_argument("--side", default="", choices=("",) + SIDES,
                   help="front | right | left (default: the technique's preferred)")
    p.add_argument("--robot", type=ROBOT, default="seed_measured", help="robot name or YAML")
    p.add_argument("--target", type=Number(float), nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help="target in the arm frame A [m] (default: the opponent's)")
    p.add_argument("--html", default=None, type=OutputFile(),
                   help="save a Meshcat page of the plan")
    p.add_argument("--plot", default=None, type=OutputFile(),
                   help="save a PNG of q, qdot, qddot vs limits")
    add_contact_speed(p)
    add_force(p)
    p.set_defaults(func=_cli)


def _cli(args: argparse.Namespace) -> int:
    # Deferred: every `shunjun` command imports this module to register its parser, and
    # the planner (toppra, the IK, the numba kernels) and matplotlib take ~1.5 s to import.
    from shunjun_drake.planning.model import PlanningModel
    from shunjun_drake.planning.planner import plan_strike, warm_up
    from shunjun_drake.planning.show import plot_plan, show_plan
    from shunjun_drake.planning.strike import PlannerOptions, StrikeRequest
    robot = resolve_robot(args.robot)
    model = PlanningModel(robot, opponent=scene.OpponentPlacement())
    options = PlannerOptions()
    if args.contact_speed is not None:
        options.contact_speed_m_s = args.contact_speed
    warm_s = warm_up(model, options=options)   # one-time costs: plan_ms is the plan's own
    target = args.target or list(model.target_centre_O_to_A(TECHNIQUE_TARGET[args.technique]))
    plan = plan_strike(StrikeRequest(args.technique, list(target), args.side, 1), model=model,
                       options=options)
    if args.plot:
        plot_plan(plan, robot, args.plot)
    if args.html:
        meshcat = Meshcat()
        builder = DiagramBuilder()
        plant, sg = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
        add_scene(plant, robot=robot, opponent=scene.OpponentPlacement())
        plant.Finalize()
        MeshcatVisualizer.AddToBuilder(builder, sg, meshcat,
                                       MeshcatVisualizerParams(role=Role.kIllustration))
        diagram = builder.Build()
        ctx = diagram.CreateDefaultContext()
        plant.SetPositions(plant.GetMyMutableContextFromRoot(ctx),
                           plan.postures_servo[2] + robot.offsets)
        diagram.ForcedPublish(ctx)
        show_plan(meshcat, model, plan)
        frame_scene(meshcat, X_WA=model.X_WA, opponent=scene.OpponentPlacement())
        save_page(meshcat, args.html)
    fig = {k: v for k, v in plan.figures.items() if isinstance(v, (int, float, str))}
    fig.update(warm_up_ms=round(warm_s * 1e3, 1), technique=args.technique, side=plan.side,
               contact_time_s=plan.contact_time_s,
               duration_s=plan.duration_s, strike_servo_rad=plan.postures_servo[2].round(4).tolist())
    print(json.dumps(fig))
    return 0
