import numpy as np
import pytest

from shunjun_drake.ics.emulator import SteppedClock


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def stepped_clock():
    return SteppedClock()

