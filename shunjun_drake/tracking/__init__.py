"""Tracking the opponent's targets across frames and predicting where they will be.

Modules, from the bottom up: prediction (TargetPrediction, the interface the
planner reads), kalman (one target's constant-velocity or -acceleration
Kalman filter), tracker (association by kind and gate, birth and death,
predictions), system (the TargetTracker between CameraToArm and the selector).
The package reads duck-typed targets (``kind``, ``position_A``,
``covariance_A``): it sits below the parts that use it (planning's aim at a
moving target) and imports only the ground floor.
"""

from shunjun_drake.tracking.kalman import KalmanTrack, process_noise, transition
from shunjun_drake.tracking.prediction import TargetPrediction
from shunjun_drake.tracking.system import TargetTracker
from shunjun_drake.tracking.tracker import MultiTargetTracker, Track, TrackerOptions

__all__ = ["KalmanTrack", "MultiTargetTracker", "TargetPrediction", "TargetTracker", "Track",
           "TrackerOptions", "process_noise", "transition"]
