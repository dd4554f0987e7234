"""The calibration file: a versioned, signed YAML of the solved map and robot, with provenance.

``load_calibration(path) -> Calibration`` is a pure function (no side
effects, no global state): the station calls it and then
``apply_calibration(robot, calib)`` to get the controller's calibrated
RobotParams; ``calib.transform()`` gives the camera<->arm map.

A calibration is complete or refused. The file (``schema_version: 2``) holds
every field (the version, the robot, all 15 parameters, their standard
deviations and the provenance) and ends in the line
``content_sha256: <hex>``: the SHA-256 of the file's UTF-8 text without that
line (line ends read as ``\n``). A file cut short, damaged or edited by hand
fails the check and is refused; after a deliberate edit,
``python -m shunjun_drake.calibration sign FILE`` (``sign_calibration``)
checks the content as a load does and writes it back signed. Version-1 files
(no checksum, so a cut-short one cannot be told from a whole one) are refused;
``sign`` upgrades one that is complete, on its owner's word.

A calibration holds for one camera: ``camera_serial`` records the camera the
samples were measured with (its serial; ``"sim"`` for the simulated camera),
and :func:`check_camera` refuses it for another. A file written before it was
recorded loads with ``camera_serial: ""`` (unknown), accepted with a warning.

``covariance`` keeps the solver's full 15x15 covariance of the parameters (rows
and columns in PARAMETER_NAMES' order, SI units), signed with the rest: the
camera map's and the arm's errors are strongly correlated in a fit, so the
standard deviations alone overstate what a strike is unsure of. It must be
symmetric, positive semi-definite and agree with ``std`` on its diagonal. A file
written before it was kept loads with ``covariance: []`` (a warning), and
:meth:`Calibration.parameter_covariance` then falls back to the diagonal of
``std`` squared.
"""


import dataclasses
import datetime
import hashlib
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed

from shunjun_drake import __version__
from shunjun_drake.atomic import write_text
from shunjun_drake.calibration.model import PARAMETER_NAMES, ModelParameters
from shunjun_drake.calibration.samples import read_samples
from shunjun_drake.calibration.solver import ROBUST_LOSSES, SOLVERS
from shunjun_drake.config import YamlText, check, load_yaml, parse_yaml, read_text, spec
from shunjun_drake.errors import CalibrationError, ConfigError, ModelFileError
from shunjun_drake.robot import NUM_JOINTS, PER_JOINT, RobotParams

log = logging.getLogger(__name__)

SCHEMA_VERSION = 2
#: The key of the file's last line, the SHA-256 of the rest of the file.
CHECKSUM_KEY = "content_sha256"
_CHECKSUM_LINE = re.compile(rf"^{CHECKSUM_KEY}:.*(?:\n|$)", re.MULTILINE)
_HEADER = ("# shunjun_drake calibration (SI units; p_C = S R p_A + t)\n"
           "# The last line signs the rest: after an edit, re-sign it with\n"
           "# `python -m shunjun_drake.calibration sign FILE` (or solve it again).\n")
_FIX = "A calibration is written by `shunjun calibrate solve`; solve it again."
_SHA256 = re.compile(r"[0-9a-f]{64}")

#: The bounds of a calibrated arm's lengths: those of RobotParams (robot.py).
_LENGTH_SPEC = {f.name: f.metadata for f in dataclasses.fields(RobotParams)}


@dataclass
class CalibrationProvenance:
    """Where a calibration came from and how well it fits (residuals in metres, at most 10 m)."""

    samples_file: str = ""
    samples_sha256: str = ""            # "" or 64 hex digits
    date: str = ""                      # ISO 8601, UTC
    software_version: str = __version__
    num_samples: int = field(default=0, metadata=spec(0, 10**7))
    solver: str = field(default="", metadata=spec(choices=("", *SOLVERS)))
    robust_loss: str = field(default="", metadata=spec(choices=("", *ROBUST_LOSSES)))  # "": least squares
    outliers: list[int] = field(default_factory=list, metadata=spec(0, 10**7))  # sample indices
    initial_mean_residual_m: float = field(default=0.0, metadata=spec(0, 10, "m"))
    mean_residual_m: float = field(default=0.0, metadata=spec(0, 10, "m"))
    rms_residual_m: float = field(default=0.0, metadata=spec(0, 10, "m"))
    max_residual_m: float = field(default=0.0, metadata=spec(0, 10, "m"))
    holdout_rms_m: float = field(default=-1.0, metadata=spec(-1, 10, "m"))  # -1: no hold-out
    # Infinite when the poses left a parameter undetermined (--allow-unobservable).
    condition_number: float = field(default=0.0, metadata=spec(0, finite=False))
    warnings: list[str] = field(default_factory=list)

    def cross_checks(self):
        if self.samples_sha256 and not _SHA256.fullmatch(self.samples_sha256):
            yield "samples_sha256", "expected \"\" or 64 lowercase hex digits"
        if -1 < self.holdout_rms_m < 0:
            yield "holdout_rms_m", "expected -1 (no hold-out) or a residual >= 0 m"
        for i, k in enumerate(self.outliers):
            if k >= self.num_samples:
                yield f"outliers[{i}]", f"expected a sample index below num_samples = {self.num_samples}"


@dataclass
class Calibration:
    """A solved camera-to-arm map and arm geometry (SI units).

    The camera sees an arm point p_A at p_C = S R p_A + t, S = diag(1, s_y, s_z).
    Bounds: the camera within 2 m of the arm, scales within (0.5, 2), lengths
    and offsets within RobotParams' bounds.
    """

    schema_version: int = SCHEMA_VERSION
    robot_name: str = field(default="", metadata=spec(nonempty=True))  # RobotParams.name it calibrates
    # The camera it holds for: its serial ("sim" for the simulated camera; "" unknown).
    camera_serial: str = ""
    num_joints: int = NUM_JOINTS
    rotation_vector_rad: list[float] = field(default_factory=lambda: [0.0] * 3,
                                             metadata=spec(-2 * np.pi, 2 * np.pi, "rad", n=3))
    translation_m: list[float] = field(default_factory=lambda: [0.0] * 3,
                                       metadata=spec(-2, 2, "m", n=3))
    scale_y: float = field(default=1.0, metadata=spec(0.5, 2, lo_open=True, hi_open=True))
    scale_z: float = field(default=1.0, metadata=spec(0.5, 2, lo_open=True, hi_open=True))
    upper_arm_m: float = field(default=0.0, metadata=_LENGTH_SPEC["upper_arm_m"])
    lower_arm_m: float = field(default=0.0, metadata=_LENGTH_SPEC["lower_arm_m"])
    wrist_to_tip_m: float = field(default=0.0, metadata=_LENGTH_SPEC["wrist_to_tip_m"])
    # Zero offsets of all joints; joint 0's is 0 (absorbed by the rotation) [rad].
    joint_offsets_rad: list[float] = field(default_factory=lambda: [0.0] * NUM_JOINTS,
                                           metadata=spec(-0.5, 0.5, "rad", **PER_JOINT))
    # One standard deviation of each of the 15 parameters, by name (SI units); no upper
    # bound: a direction the poses leave undetermined (--allow-unobservable) has a huge one.
    std: dict[str, float] = field(default_factory=dict, metadata=spec(0))
    # The parameters' 15x15 covariance in PARAMETER_NAMES' order (SI units), or [] (not
    # recorded: the diagonal of std squared).
    covariance: list[list[float]] = field(default_factory=list)
    provenance: CalibrationProvenance = field(default_factory=CalibrationProvenance)

    @property
    def params(self) -> ModelParameters:
        return ModelParameters(np.array(self.rotation_vector_rad), np.array(self.translation_m),
                               self.scale_y, self.scale_z,
                               np.array([self.upper_arm_m, self.lower_arm_m, self.wrist_to_tip_m]),
                               np.array(self.joint_offsets_rad[1:]))

    def parameter_covariance(self) -> np.ndarray:
        """The (15, 15) covariance of the parameters: the recorded one, or (none recorded)
        the diagonal of the standard deviations squared, which ignores their correlations."""
        if self.covariance:
            return np.array(self.covariance, float)
        return np.diag([float(self.std.get(n, 0.0)) ** 2 for n in PARAMETER_NAMES])

    def transform(self) -> "CameraArmTransform":
        p = self.params
        return CameraArmTransform(p.rotation, np.array(self.translation_m), p.scale)

    def cross_checks(self):
        if self.schema_version != SCHEMA_VERSION:
            yield "schema_version", CalibrationError(
                f"schema_version {self.schema_version} is not {SCHEMA_VERSION}; re-run "
                f"`shunjun calibrate solve`")
        if self.num_joints != NUM_JOINTS or len(self.joint_offsets_rad) != NUM_JOINTS:
            yield "num_joints", CalibrationError(
                f"calibration is for a {self.num_joints}-joint arm "
                f"({len(self.joint_offsets_rad)} offsets); this arm has {NUM_JOINTS}")
        if self.joint_offsets_rad[0] != 0:
            yield "joint_offsets_rad[0]", "expected 0 (the rotation absorbs joint 0's offset)"
        if set(self.std) != set(PARAMETER_NAMES):
            missing = [n for n in PARAMETER_NAMES if n not in self.std]
            extra = sorted(set(self.std) - set(PARAMETER_NAMES))
            yield "std", (f"expected the standard deviation of each of the {len(PARAMETER_NAMES)} "
                          f"parameters {list(PARAMETER_NAMES)}; missing {missing}, unknown {extra}")
        elif self.covariance:
            problem = _covariance_problem(self.covariance, self.std)
            if problem:
                yield "covariance", CalibrationError(
                    f"{problem}; solve it again (`shunjun calibrate solve`), or delete the "
                    f"`covariance` key and re-sign the file (`python -m "
                    f"shunjun_drake.calibration sign FILE`) to use the standard deviations "
                    f"alone")

    def validate(self, source: str = "calibration") -> "Calibration":
        """Self, or the error naming the first bad field (config.check)."""
        return check(self, source, fix=_FIX)


def _covariance_problem(cov: list, std: dict) -> str:
    """What is wrong with a recorded covariance ("" when it is fine)."""
    n = len(PARAMETER_NAMES)
    if len(cov) != n or any(len(row) != n for row in cov):
        return (f"expected a {n}x{n} matrix (rows and columns in the order "
                f"{list(PARAMETER_NAMES)}); got {len(cov)} rows of "
                f"{sorted({len(row) for row in cov})} values")
    c = np.array(cov, float)          # finite: the field's spec
    scale = max(float(np.abs(c).max()), 1e-300)
    asym = float(np.abs(c - c.T).max())
    if asym > 1e-9 * scale:
        return f"not symmetric (largest difference {asym:.3g} across the diagonal)"
    low = float(np.linalg.eigvalsh(c).min())
    if low < -1e-9 * scale:
        return f"not positive semi-definite (smallest eigenvalue {low:.3g})"
    s = np.array([std[name] for name in PARAMETER_NAMES])
    d = np.sqrt(np.maximum(np.diag(c), 0.0))
    if not np.allclose(d, s, rtol=1e-6, atol=1e-12 * max(float(s.max()), 1e-300)):
        k = int(np.argmax(np.abs(d - s)))
        return (f"its diagonal disagrees with `std`: {PARAMETER_NAMES[k]} has a standard "
                f"deviation of {d[k]:.6g} in the covariance and {s[k]:.6g} in `std`")
    return ""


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
                            date: str | None = None,
                            camera_serial: str | None = None) -> Calibration:
    """A Calibration (with provenance) from a CalibrationResult for `robot`; the camera
    is `camera_serial`, by default the samples file's."""
    if camera_serial is None:
        camera_serial = read_samples(samples_file)[0].camera_serial if samples_file else ""
    p = result.params
    cov = np.asarray(result.covariance, float)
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
        robot_name=robot.name, camera_serial=camera_serial, rotation_vector_rad=p.rotation_vector.tolist(),
        translation_m=p.translation_m.tolist(), scale_y=p.scale_y, scale_z=p.scale_z,
        upper_arm_m=float(p.lengths3_m[0]), lower_arm_m=float(p.lengths3_m[1]),
        wrist_to_tip_m=float(p.lengths3_m[2]), joint_offsets_rad=p.offsets5_rad.tolist(),
        std={n: float(s) for n, s in zip(PARAMETER_NAMES, result.std)},
        covariance=(0.5 * (cov + cov.T)).tolist(), provenance=prov)


def _signed(body: str) -> str:
    """body followed by its checksum line."""
    digest = hashlib.sha256(body.encode("utf-8")).hexdigest()
    return f"{body}{CHECKSUM_KEY}: {digest}\n"


def save_calibration(calib: Calibration, path: str | os.PathLike) -> Path:
    """Write the calibration YAML, signed, atomically (temp file, fsync, rename)."""
    calib.validate()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text(path, _signed(_HEADER + yaml_dump_typed(calib)))


def _read(path: Path) -> tuple[str, str, str | None]:
    """(text, text without the checksum line, the checksum or None) of a calibration file."""
    if not path.is_file():
        raise ModelFileError(f"calibration file {path} does not exist; make one with "
                             f"`shunjun calibrate solve SAMPLES -o {path}`")
    text = read_text(path, "calibration").replace("\r\n", "\n")
    lines = _CHECKSUM_LINE.findall(text)
    if len(lines) > 1:
        raise CalibrationError(f"{path}: {len(lines)} `{CHECKSUM_KEY}:` lines; a calibration has "
                               f"one, its last. {_FIX}")
    body = _CHECKSUM_LINE.sub("", text)
    digest = lines[0].partition(":")[2].strip() if lines else None
    return text, body, digest


def _version(text: str, path: Path):
    """The `schema_version` the text declares, or None."""
    try:
        plain, _ = parse_yaml(YamlText(text, str(path)))
    except ConfigError:
        return None
    return plain.get("schema_version") if isinstance(plain, dict) else None


def _load_checked(text: str, path: Path) -> Calibration:
    """The complete Calibration in text (its checksum line blanked), every field checked."""
    doc = YamlText(_CHECKSUM_LINE.sub("\n", text), str(path))
    plain, _ = parse_yaml(doc)
    version = plain.get("schema_version") if isinstance(plain, dict) else None
    if version != SCHEMA_VERSION:
        said = "no schema_version" if version is None else f"schema_version {version!r}"
        raise CalibrationError(f"{path}: {said}, not {SCHEMA_VERSION}, which this version "
                               f"reads; re-run `shunjun calibrate solve`")
    if isinstance(plain, dict) and "camera_serial" not in plain:  # written before it was kept
        doc = YamlText(doc.text.rstrip("\n") + '\ncamera_serial: ""\n', doc.name)
    if isinstance(plain, dict) and "covariance" not in plain:  # written before it was kept
        log.warning("%s records no parameter covariance (written before calibrations did); "
                    "using the standard deviations alone, which overstate a strike's error; "
                    "solve it again to record it", path)
        doc = YamlText(doc.text.rstrip("\n") + "\ncovariance: []\n", doc.name)
    return load_yaml(Calibration, doc, complete=True, fix=_FIX)


def load_calibration(path: str | os.PathLike) -> Calibration:
    """Read and check a calibration YAML (a pure function: no side effects).

    Raises:
        ModelFileError: the file does not exist.
        ConfigError: malformed YAML, unknown or missing keys, values out of range
            (file:line:column and the field named).
        CalibrationError: no checksum or a wrong one (cut short, damaged or edited),
            an unsupported schema version or joint count.
    """
    path = Path(path)
    text, body, digest = _read(path)
    if digest is None:
        if _version(text, path) == 1:
            raise CalibrationError(
                f"{path}: a schema_version 1 calibration, without the checksum that tells a "
                f"whole file from one cut short; solve it again (`shunjun calibrate solve "
                f"SAMPLES -o {path}`) or, if you know it is whole, upgrade it with "
                f"`python -m shunjun_drake.calibration sign {path}`")
        raise CalibrationError(
            f"{path}: no `{CHECKSUM_KEY}:` line, so the file is incomplete (cut short?) or was "
            f"not written by `shunjun calibrate solve`; solve it again (`shunjun calibrate "
            f"solve SAMPLES -o {path}`)")
    if digest != hashlib.sha256(body.encode("utf-8")).hexdigest():
        raise CalibrationError(
            f"{path}: `{CHECKSUM_KEY}` does not match the content, so the file was edited or "
            f"damaged after it was written; solve it again (`shunjun calibrate solve SAMPLES "
            f"-o {path}`) or, if the edit was deliberate, re-sign it with "
            f"`python -m shunjun_drake.calibration sign {path}`")
    return _load_checked(text, path)


def sign_calibration(path: str | os.PathLike) -> Path:
    """Check a hand-edited (or version-1) calibration as a load does and write it back signed.

    The checksum is not compared: signing is the owner's word that the
    content is meant. Everything else is checked, and the file is rewritten
    in the canonical form (version 2, every field, a new checksum line).
    """
    path = Path(path)
    text, _, _ = _read(path)
    if _version(text, path) == 1:
        text = re.sub(r"^schema_version:\s*1\s*$", f"schema_version: {SCHEMA_VERSION}", text,
                      count=1, flags=re.MULTILINE)
    return save_calibration(_load_checked(text, path), path)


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


def check_camera(calib: Calibration, serial: str, source: str = "calibration") -> None:
    """Refuse a calibration made with another camera than `serial` ("" = unknown camera).

    Raises:
        CalibrationError: both cameras are known and they differ.
    """
    if not serial:
        return
    if not calib.camera_serial:
        log.warning("%s records no camera (written before calibrations did); accepting it for "
                    "camera %r; solve it again to record the camera", source, serial)
        return
    if calib.camera_serial != serial:
        raise CalibrationError(
            f"{source} was made with camera {calib.camera_serial!r}, and this station's camera "
            f"is {serial!r}: a calibration holds for the camera it was measured with; "
            f"calibrate this camera (`shunjun calibrate collect` then `solve`) or use its "
            f"calibration")
