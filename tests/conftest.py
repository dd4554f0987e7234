import numpy as np
import pytest
from pydrake.systems.framework import EventStatus


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


class SteppedClock:
    """A clock for ``IcsEmulator(clock=...)`` that moves only when told: set ``t`` [s], or
    :meth:`follow` a Simulator so that the emulated servos move in simulation time, and
    what they report does not depend on how fast a busy machine runs the loop."""

    def __init__(self, t: float = 0.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def follow(self, simulator) -> None:
        """Set ``t`` to the simulator's time after every step (before the next update)."""
        def monitor(context):
            self.t = context.get_time()
            return EventStatus.Succeeded()
        simulator.set_monitor(monitor)


@pytest.fixture
def stepped_clock():
    return SteppedClock()



@pytest.fixture(autouse=True, scope="session")
def _run_logs_in_a_temporary_folder(tmp_path_factory):
    """Commands that drive the robot write a run log (cli/log.py); the tests' go here (for
    the whole session: module fixtures run commands too)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SHUNJUN_LOG_DIR", str(tmp_path_factory.mktemp("run_logs")))
        yield
