"""The station playing a trajectory: a TrajectorySource on its `position` input."""

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.station.builder import Station, make_station
from shunjun_drake.station.scenario import Scenario


def station_playing(scenario: Scenario, trajectory: PiecewisePolynomial, *,
                    meshcat=None) -> tuple[Diagram, Station]:
    """(diagram, station): the station with `trajectory` (servo angles) on its `position`."""
    station = make_station(scenario, meshcat=meshcat)
    builder = DiagramBuilder()
    builder.AddSystem(station)
    source = builder.AddSystem(TrajectorySource(trajectory))
    builder.Connect(source.get_output_port(), station.GetInputPort("position"))
    return builder.Build(), station
