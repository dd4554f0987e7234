"""`shunjun demo`: the whole simulated robot -- calibrate, detect, strike (match.py).

Also here: the station playing a trajectory (`station_playing`) and the true
centre of a target (`target_centre_A`), which the match uses.
"""

import logging
from pathlib import Path

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake import scene
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.scenario import Scenario
from shunjun_drake.visualization import frame_scene, save_page

log = logging.getLogger(__name__)


def target_centre_A(kind: str, placement: scene.OpponentPlacement) -> np.ndarray:
    """True centre of one of the opponent's targets in the arm frame A [m]."""
    p_O = scene.opponent_target_centres_O()[kind]
    return (scene.X_WA.inverse() @ placement.X_WO()) @ p_O


def station_playing(scenario: Scenario, trajectory: PiecewisePolynomial, *, meshcat=None):
    """(diagram, station): the station with `trajectory` (servo angles) on its `position`."""
    station = make_station(scenario, meshcat=meshcat)
    builder = DiagramBuilder()
    builder.AddSystem(station)
    source = builder.AddSystem(TrajectorySource(trajectory))
    builder.Connect(source.get_output_port(), station.GetInputPort("position"))
    return builder.Build(), station


def run_demo(scenario: Scenario, *, html: str | None = None, poses: int = 50,
             techniques=None, seed: int = 0, workdir=None, progress=None,
             closed_loop: bool = False) -> dict:
    """The demo: calibrate, look, locate the opponent, strike every seen target under the
    rules (see match.py); returns the figures. `html` saves the Meshcat recording."""
    from shunjun_drake.app.match import DemoOptions, run_match_demo
    meshcat = None
    if html:
        from pydrake.geometry import StartMeshcat
        meshcat = StartMeshcat()
    options = DemoOptions(poses=poses, seed=seed, closed_loop=closed_loop)
    if techniques:
        options.techniques = list(techniques)
    figures = run_match_demo(scenario, options=options, meshcat=meshcat,
                             workdir=Path(workdir) if workdir else None, progress=progress)
    if html and meshcat is not None:
        frame_scene(meshcat, opponent=scenario.opponent)
        figures["html"] = str(save_page(meshcat, html))
    return figures
