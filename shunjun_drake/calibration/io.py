"""The calibration file: a versioned YAML of the solved map and robot, with provenance.

``load_calibration(path) -> Calibration`` is a pure function (no side
effects, no global state): the station calls it and then
``apply_calibration(robot, calib)`` to get the controller's calibrated
RobotParams; ``calib.transform()`` gives the camera<->arm map.
"""


import datetime
import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load_file, yaml_load_typed

from shunjun_drake import __version__
from shunjun_drake.calibration.model import PARAMETER_NAMES, ModelParameters
from shunjun_drake.errors import CalibrationError, ConfigError, ModelFileError
from shunjun_drake.robot import NUM_JOINTS, RobotParams

SCHEMA_VERSION = 1


@dataclass
class CalibrationProvenance:
    """Where a calibration came from and how well it fits (residuals in metres)."""

    samples_file: str = ""
    samples_sha256: str = ""
    date: str = ""                      # ISO 8601, UTC
    software_version: str = __version__
    num_samples: int = 0
    solver: str = ""
    robust_loss: str = ""               # "" for least squares
    outliers: list[int] = field(default_factory=list)
    initial_mean_residual_m: float = 0.0
    mean_residual_m: float = 0.0
    rms_residual_m: float = 0.0
    max_residual_m: float = 0.0
    holdout_rms_m: float = -1.0         # -1 when no hold-out was run
    condition_number: float = 0.0
    warnings: list[str] = field(default_factory=list)


@dataclass
class Calibration:
    """A solved camera-to-arm map and arm geometry (SI units).

    The camera sees an arm point p_A at p_C = S R p_A + t, S = diag(1, s_y, s_z).
    """

    schema_version: int = SCHEMA_VERSION
    robot_name: str = ""                # RobotParams.name this calibrates
    num_joints: int = NUM_JOINTS
    rotation_vector_rad: list[float] = field(default_factory=lambda: [0.0] * 3)
    translation_m: list[float] = field(default_factory=lambda: [0.0] * 3)
    scale_y: float = 1.0
    scale_z: float = 1.0
    upper_arm_m: float = 0.0
    lower_arm_m: float = 0.0
    wrist_to_tip_m: float = 0.0
    # Zero offsets of all joints; joint 0's is 0 (absorbed by the rotation) [rad].
    joint_offsets_rad: list[float] = field(default_factory=lambda: [0.0] * NUM_JOINTS)
    # One standard deviation of each of the 15 parameters, by name (SI units).
    std: dict[str, float] = field(default_factory=dict)
    provenance: CalibrationProvenance = field(default_factory=CalibrationProvenance)

    @property
    def params(self) -> ModelParameters:
        return ModelParameters(np.array(self.rotation_vector_rad), np.array(self.translation_m),
                               self.scale_y, self.scale_z,
                               np.array([self.upper_arm_m, self.lower_arm_m, self.wrist_to_tip_m]),
                               np.array(self.joint_offsets_rad[1:]))

    def transform(self) -> "CameraArmTransform":
        p = self.params
        return CameraArmTransform(p.rotation, np.array(self.translation_m), p.scale)

    def validate(self, source: str = "calibration") -> "Calibration":
        if self.schema_version != SCHEMA_VERSION:
            raise CalibrationError(f"{source}: schema_version {self.schema_version} is not "
                                   f"{SCHEMA_VERSION}; re-run `shunjun calibrate solve`")
        if self.num_joints != NUM_JOINTS or len(self.joint_offsets_rad) != NUM_JOINTS:
            raise CalibrationError(f"{source}: calibration is for a {self.num_joints}-joint arm "
                                   f"({len(self.joint_offsets_rad)} offsets); this arm has "
                                   f"{NUM_JOINTS}")
        for name, n in (("rotation_vector_rad", 3), ("translation_m", 3)):
            if len(getattr(self, name)) != n:
                raise ConfigError(f"{source}: `{name}` needs {n} numbers, got "
                                  f"{getattr(self, name)}")
        values = [*self.rotation_vector_rad, *self.translation_m, self.scale_y, self.scale_z,
                  self.upper_arm_m, self.lower_arm_m, self.wrist_to_tip_m, *self.joint_offsets_rad]
        if not np.all(np.isfinite(values)):
            raise ConfigError(f"{source}: non-finite values in the calibration: {values}")
        if not (0.5 < self.scale_y < 2 and 0.5 < self.scale_z < 2):
            raise ConfigError(f"{source}: scales s_y={self.scale_y}, s_z={self.scale_z} must be "
                              f"within (0.5, 2)")
        return self


@dataclass
class CameraArmTransform:
    """The camera<->arm map: p_C = S R p_A + t and p_A = R^T S^-1 (p_C - t)."""

    R: np.ndarray          # (3, 3) rotation
    t: np.ndarray          # (3,) arm origin in C [m]
    scale: np.ndarray      # (3,) diag of S, scale[0] = 1

    @property
    def M_CA(self) -> np.ndarray:
        """S R: the linear part of arm -> camera."""
        return self.scale[:, None] * self.R

    @property
    def M_AC(self) -> np.ndarray:
        """R^T S^-1: the linear part of camera -> arm."""
        return self.R.T / self.scale[None, :]

    def to_arm(self, p_C: np.ndarray) -> np.ndarray:
        """Points (..., 3) in C to A [m]."""
        return (np.asarray(p_C, float) - self.t) @ self.M_AC.T

    def to_camera(self, p_A: np.ndarray) -> np.ndarray:
        """Points (..., 3) in A to C [m]."""
        return np.asarray(p_A, float) @ self.M_CA.T + self.t

    def covariance_to_arm(self, cov_C: np.ndarray) -> np.ndarray:
        M = self.M_AC
        return M @ np.asarray(cov_C, float) @ M.T

    def camera_position_A(self) -> np.ndarray:
        """The camera's optical centre in A [m]."""
        return self.to_arm(np.zeros(3))


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 16), b""):
            h.update(chunk)
    return h.hexdigest()


def calibration_from_result(result, robot: RobotParams, *, samples_file: str | os.PathLike = "",
                            date: str | None = None) -> Calibration:
    """A Calibration (with provenance) from a CalibrationResult for `robot`."""
    p = result.params
    prov = CalibrationProvenance(
        samples_file=str(samples_file),
        samples_sha256=file_sha256(samples_file) if samples_file else "",
        date=date or datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        num_samples=int(len(result.residuals_m)), solver=result.solver,
        robust_loss=result.robust or "", outliers=[int(i) for i in result.outliers],
        initial_mean_residual_m=float(np.mean(result.initial_residuals_m)),
        mean_residual_m=result.mean_residual_m, rms_residual_m=result.rms_residual_m,
        max_residual_m=result.max_residual_m,
        holdout_rms_m=-1.0 if result.holdout_rms_m is None else result.holdout_rms_m,
        condition_number=float(result.condition_number), warnings=list(result.warnings))
    return Calibration(
        robot_name=robot.name, rotation_vector_rad=p.rotation_vector.tolist(),
        translation_m=p.translation_m.tolist(), scale_y=p.scale_y, scale_z=p.scale_z,
        upper_arm_m=float(p.lengths3_m[0]), lower_arm_m=float(p.lengths3_m[1]),
        wrist_to_tip_m=float(p.lengths3_m[2]), joint_offsets_rad=p.offsets5_rad.tolist(),
        std={n: float(s) for n, s in zip(PARAMETER_NAMES, result.std)}, provenance=prov)


def save_calibration(calib: Calibration, path: str | os.PathLike) -> Path:
    """Write the calibration YAML atomically (temp file, fsync, rename)."""
    calib.validate()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    text = "# shunjun_drake calibration (SI units; p_C = S R p_A + t)\n" + yaml_dump_typed(calib)
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def load_calibration(path: str | os.PathLike) -> Calibration:
    """Read and check a calibration YAML (a pure function: no side effects).

    Raises:
        ModelFileError: the file does not exist.
        ConfigError: malformed YAML, unknown keys or non-finite values.
        CalibrationError: an unsupported schema version or joint count.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"calibration file {path} does not exist; make one with "
                             f"`shunjun calibrate solve SAMPLES -o {path}`")
    try:
        raw = yaml_load_file(str(path))
    except RuntimeError as e:
        raise ConfigError(f"{path}: not a YAML file: {e}") from e
    if not isinstance(raw, dict) or "schema_version" not in raw:
        raise CalibrationError(f"{path}: not a calibration file (no `schema_version`)")
    if raw["schema_version"] != SCHEMA_VERSION:
        raise CalibrationError(f"{path}: schema_version {raw['schema_version']!r} is not "
                               f"{SCHEMA_VERSION}, which this version reads; re-run "
                               f"`shunjun calibrate solve`")
    try:
        calib = yaml_load_typed(schema=Calibration, filename=str(path))
    except RuntimeError as e:
        raise ConfigError(f"{path}: not a calibration file: {e}") from e
    return calib.validate(str(path))


def apply_calibration(robot: RobotParams, calib: Calibration) -> RobotParams:
    """`robot` with the calibration's lengths and offsets (offset 0 = 0); a new object.

    Raises:
        CalibrationError: the calibration was made for another robot (name) or
            another joint count.
    """
    calib.validate()
    if calib.robot_name != robot.name:
        raise CalibrationError(
            f"calibration is for robot {calib.robot_name!r}, not {robot.name!r}; use the "
            f"robot it was made with or re-calibrate this one")
    if len(robot.joint_offsets_rad) != calib.num_joints:
        raise CalibrationError(f"robot {robot.name!r} has {len(robot.joint_offsets_rad)} joints, "
                               f"the calibration {calib.num_joints}")
    try:
        return robot.replace(upper_arm_m=calib.upper_arm_m, lower_arm_m=calib.lower_arm_m,
                             wrist_to_tip_m=calib.wrist_to_tip_m,
                             joint_offsets_rad=[float(v) for v in calib.joint_offsets_rad])
    except ConfigError as e:
        raise CalibrationError(f"the calibrated robot is out of range ({e}); the calibration "
                               f"is not plausible for {robot.name!r}") from e
