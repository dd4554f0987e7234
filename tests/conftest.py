import numpy as np
import pytest

from shunjun_drake.ics.emulator import SteppedClock


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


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
