"""The station: scenario dataclasses and make_station (simulation, replay or the real robot)."""

from shunjun_drake.station.builder import ServoToTrueState, Station, make_station  # noqa: F401
from shunjun_drake.station.camera import add_camera_source, make_camera_scene  # noqa: F401
from shunjun_drake.station.playback import station_playing
from shunjun_drake.station.scenario import (  # noqa: F401
    Scenario,
    SimServos,
    controller_robot,
    load_scenario,
    validate_scenario,
)
