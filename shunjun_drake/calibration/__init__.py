"""Camera-arm calibration: samples, the MathematicalProgram solver, the file, the system.

Public entry points:

* ``solve_calibration(samples, robot=..., options=SolveOptions(...))`` -> CalibrationResult
* ``calibration_from_result``, ``save_calibration``, ``load_calibration(path)`` (pure)
* ``apply_calibration(robot, calib)`` -> the calibrated RobotParams
* ``CameraArmTransform`` (``calib.transform()``): to_arm / to_camera
* ``CameraToArm``: LeafSystem, ``targets_C`` -> ``targets_A``, ``obstacles_C`` -> ``obstacles_A``
* ``CalibrationSample``, ``SamplesWriter``, ``read_samples``: the samples file
* ``generate_poses``: D-optimal, visible, collision-free calibration poses
"""

from shunjun_drake.calibration.io import (
                 SCHEMA_VERSION,
                 Calibration,
                 CalibrationProvenance,
                 CameraArmTransform,
                 apply_calibration,
                 calibration_from_result,
                 file_sha256,
                 load_calibration,
                 save_calibration,
)
from shunjun_drake.calibration.model import (
                 NUM_PARAMETERS,
                 PARAMETER_NAMES,
                 ModelParameters,
                 factor_scale_rotation,
                 predict,
                 residuals_and_jacobian,
)
from shunjun_drake.calibration.poses import CameraModel, PoseSet, Workspace, generate_poses
from shunjun_drake.calibration.samples import (
                 CalibrationSample,
                 SamplesHeader,
                 SamplesWriter,
                 read_samples,
                 samples_to_arrays,
                 write_samples,
)
from shunjun_drake.calibration.solver import CalibrationResult, SolveOptions, solve_calibration
from shunjun_drake.calibration.system import (
    ArmTarget,
    CameraToArm,
    obstacles_to_arm,
    target_to_arm,
)

__all__ = [n for n in dir() if not n.startswith("_")]
