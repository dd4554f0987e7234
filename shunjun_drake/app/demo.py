"""`shunjun demo`: the whole simulated robot -- calibrate, detect, strike (match.py).

Options are passed on to the match (app/match.py); `html` saves the Meshcat
recording as a standalone page framed on the scene.
"""

import logging
from pathlib import Path

from pydrake.geometry import StartMeshcat

from shunjun_drake.app.match import DemoOptions, run_match_demo
from shunjun_drake.station.scenario import Scenario
from shunjun_drake.visualization import frame_scene, save_page

log = logging.getLogger(__name__)


def run_demo(scenario: Scenario, *, html: str | None = None, poses: int = 50,
             techniques=None, seed: int = 0, workdir=None, progress=None,
             closed_loop: bool = False, overwrite: bool = False,
             contact_speed_m_s: float | None = None) -> dict:
    """The demo: calibrate, look, locate the opponent, strike every seen target under the
    rules (see match.py); returns the figures. `html` saves the Meshcat recording;
    `overwrite` replaces the files an earlier run left in `workdir`."""
    meshcat = None
    if html:
        meshcat = StartMeshcat()
    options = DemoOptions(poses=poses, seed=seed, closed_loop=closed_loop, overwrite=overwrite)
    if contact_speed_m_s is not None:
        options.contact_speed_m_s = contact_speed_m_s
    if techniques:
        options.techniques = list(techniques)
    figures = run_match_demo(scenario, options=options, meshcat=meshcat,
                             workdir=Path(workdir) if workdir else None, progress=progress)
    if html and meshcat is not None:
        frame_scene(meshcat, opponent=scenario.opponent)
        figures["html"] = str(save_page(meshcat, html))
    return figures
