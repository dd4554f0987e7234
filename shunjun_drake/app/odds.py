"""What a bout is uncertain of, for its strikes' hit probabilities (planning/probability.py):
the calibration's parameters with their covariance."""

from __future__ import annotations

from shunjun_drake.planning.probability import StrikeUncertainty


def calibration_uncertainty(calibration) -> StrikeUncertainty:
    """The Calibration's 15 parameters and their full covariance (the solver's, kept in its
    YAML: the camera map's and the arm's errors largely cancel, which the standard
    deviations alone would overstate); a calibration without one falls back to the
    diagonal (Calibration.parameter_covariance). The target's covariance comes with each
    request (the detector's)."""
    return StrikeUncertainty(calibration.params.to_vector(), calibration.parameter_covariance())
