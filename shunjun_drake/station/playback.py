"""The station playing a trajectory: a TrajectorySource on its `position` input."""

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake.runlog.record import log_station
from shunjun_drake.station.builder import Station, make_station
from shunjun_drake.station.scenario import Scenario


def station_playing(scenario: Scenario, trajectory: PiecewisePolynomial, *,
                    meshcat=None, log_segment: str = "station") -> tuple[Diagram, Station]:
    """(diagram, station): the station with `trajectory` (servo angles) on its `position`;
    its servo traffic goes into the run log's segment `log_segment` (when a log is open)."""
    station = make_station(scenario, meshcat=meshcat)
    builder = DiagramBuilder()
    builder.AddSystem(station)
    source = builder.AddSystem(TrajectorySource(trajectory))
    builder.Connect(source.get_output_port(), station.GetInputPort("position"))
    log_station(builder, station, segment=log_segment)
    return builder.Build(), station
