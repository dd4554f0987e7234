"""What a bout is uncertain of, for its strikes' hit probabilities (planning/probability.py):
the calibration's parameters with their standard deviations."""

from __future__ import annotations

import numpy as np

from shunjun_drake.calibration.model import PARAMETER_NAMES
from shunjun_drake.planning.probability import StrikeUncertainty


def calibration_uncertainty(calibration) -> StrikeUncertainty:
    """The Calibration's 15 parameters and their covariance, diagonal: its YAML keeps each
    parameter's standard deviation, not their correlations (which, for a camera-to-arm
    fit, mostly cancel between the camera map and the arm: the diagonal overstates the
    error). The target's covariance comes with each request (the detector's)."""
    std = np.array([float(calibration.std.get(name, 0.0)) for name in PARAMETER_NAMES])
    return StrikeUncertainty(calibration.params.to_vector(), np.diag(std ** 2))
