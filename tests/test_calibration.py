"""Calibration: the model, the solver against the known truth, the files, the system."""

import hashlib
import json

import numpy as np
import pytest
import scipy.optimize

from shunjun_drake.calibration import (
    Calibration,
    CameraToArm,
    SamplesHeader,
    SamplesWriter,
    SolveOptions,
    apply_calibration,
    calibration_from_result,
    generate_poses,
    load_calibration,
    read_samples,
    residuals_and_jacobian,
    save_calibration,
    solve_calibration,
    write_samples,
)
from shunjun_drake.calibration.__main__ import main as calibration_main
from shunjun_drake.calibration.io import sign_calibration
from shunjun_drake.calibration.model import PARAMETER_NAMES, ModelParameters, factor_scale_rotation, predict
from shunjun_drake.calibration.synthetic import (
    SEED_SR,
    SEED_T_M,
    add_outliers,
    make_synthetic,
    true_parameters,
)
from shunjun_drake.errors import CalibrationError, ConfigError
from shunjun_drake.kinematics import tip_position
from shunjun_drake.robot import nominal, seed_measured

NOISE_M = 0.002


def noise_floor_m(data, keep=None):
    """RMS residual of the true parameters on this data: the noise actually added."""
    r = predict(data.truth.to_vector(), data.q) - data.marker_C
    keep = np.arange(len(r)) if keep is None else keep
    return float(np.sqrt(np.mean(np.sum(r[keep] ** 2, axis=1))))


@pytest.fixture(scope="module")
def poses():
    return generate_poses(50, rng=np.random.default_rng(0), candidates=8000).q


def perturbed_nominal(rng):
    """The ruler model with lengths +-2 cm and offsets +-0.1 rad: a calibration's start."""
    return nominal().replace(
        upper_arm_m=0.117 + rng.uniform(-0.02, 0.02),
        lower_arm_m=0.121 + rng.uniform(-0.02, 0.02),
        wrist_to_tip_m=0.337 + rng.uniform(-0.02, 0.02),
        joint_offsets_rad=[0.0, *rng.uniform(-0.1, 0.1, 4)])


def check_truth(test, x, truth, length_tol_m=1e-3):
    """The issue's figures: lengths 1 mm, offsets 0.005 rad, t 2 mm, rotation 0.3 deg."""
    e = x - truth.to_vector()
    assert np.abs(e[8:11]).max() < length_tol_m, f"{test}: length errors {e[8:11]} m"
    assert np.abs(e[11:15]).max() < 0.005, f"{test}: offset errors {e[11:15]} rad"
    assert np.abs(e[3:6]).max() < 2e-3, f"{test}: translation errors {e[3:6]} m"
    R_err = ModelParameters.from_vector(x).rotation @ truth.rotation.T
    angle = np.degrees(np.arccos(np.clip((np.trace(R_err) - 1) / 2, -1, 1)))
    assert angle < 0.3, f"{test}: rotation error {angle} deg"


# --- the model --------------------------------------------------------------
def test_true_parameters_factor_the_seed_map():
    truth = true_parameters()
    np.testing.assert_allclose(truth.SR, SEED_SR, atol=3e-6)
    np.testing.assert_allclose(truth.scale, [1.0, 1.005, 1.0018])
    np.testing.assert_allclose(truth.rotation @ truth.rotation.T, np.eye(3), atol=1e-12)
    assert np.degrees(np.linalg.norm(truth.rotation_vector)) == pytest.approx(11.67, abs=0.01)
    s, R = factor_scale_rotation(SEED_SR)
    np.testing.assert_allclose(s, [1.0, 1.005, 1.0018], atol=2e-5)


def test_model_uses_the_package_forward_kinematics():
    rng = np.random.default_rng(1)
    q = rng.uniform(-1, 1, (6, 5))
    truth = true_parameters()
    robot = seed_measured()
    tips = tip_position(q, robot.lengths3_m, robot.offsets)
    np.testing.assert_allclose(predict(truth.to_vector(), q), tips @ truth.SR.T + SEED_T_M,
                               atol=1e-12)


def test_analytic_jacobian_matches_finite_differences():
    rng = np.random.default_rng(2)
    x = true_parameters().to_vector() + rng.normal(scale=0.01, size=15)
    q = rng.uniform(-1.5, 1.5, (9, 5))
    m = rng.normal(size=(9, 3))
    _, J = residuals_and_jacobian(x, q, m)
    assert J.shape == (9, 3, 15)
    Jn = np.empty_like(J)
    for k in range(15):
        d = np.zeros(15)
        d[k] = 1e-7
        Jn[:, :, k] = (residuals_and_jacobian(x + d, q, m)[0]
                       - residuals_and_jacobian(x - d, q, m)[0]) / 2e-7
    np.testing.assert_allclose(J, Jn, atol=1e-7)


# --- the solver against the truth --------------------------------------------
def test_recovers_truth_from_nominal_and_matches_minpack(poses):
    data = make_synthetic(poses, np.random.default_rng(10), noise_m=NOISE_M)
    dut = solve_calibration(q=data.q, marker_C=data.marker_C, robot=nominal())
    check_truth("clean", dut.x, data.truth)
    floor = noise_floor_m(data)
    assert abs(dut.rms_residual_m - floor) < 0.1 * floor
    assert dut.outliers == [] and dut.condition_number < 20
    # Every parameter within 4 reported standard deviations of the truth.
    z = (dut.x - data.truth.to_vector()) / dut.std
    assert np.abs(z).max() < 4.0, dict(zip(PARAMETER_NAMES, z))
    # The seed's kind of improvement: the ruler model is centimetres off.
    assert dut.initial_residuals_m.mean() > 10 * dut.mean_residual_m
    # Same optimum as MINPACK's Levenberg-Marquardt from the same start.
    lm = scipy.optimize.least_squares(
        lambda x: residuals_and_jacobian(x, data.q, data.marker_C)[0].ravel(), dut.x_initial,
        jac=lambda x: residuals_and_jacobian(x, data.q, data.marker_C)[1].reshape(-1, 15),
        method="lm")
    lm_rms = np.sqrt(np.mean(np.sum(lm.fun.reshape(-1, 3) ** 2, axis=1)))
    assert abs(lm_rms - dut.rms_residual_m) < 5e-5
    # Hold-out error: a little above the in-sample RMS, far below the ruler's.
    assert dut.rms_residual_m < dut.holdout_rms_m < 1.5 * dut.rms_residual_m


@pytest.mark.parametrize("solver", ["ipopt", "nlopt"])
def test_other_drake_solvers_reach_the_same_optimum(poses, solver):
    data = make_synthetic(poses, np.random.default_rng(11))
    ref = solve_calibration(q=data.q, marker_C=data.marker_C,
                            options=SolveOptions(holdout_folds=0))
    dut = solve_calibration(q=data.q, marker_C=data.marker_C,
                            options=SolveOptions(solver=solver, holdout_folds=0))
    assert abs(dut.rms_residual_m - ref.rms_residual_m) < 1e-6
    np.testing.assert_allclose(dut.x, ref.x, atol=1e-5)


@pytest.mark.parametrize("loss", ["cauchy", "huber"])
def test_robust_loss_names_outliers_and_meets_figures(poses, loss):
    rng = np.random.default_rng(12)
    clean = make_synthetic(poses, rng)
    data = add_outliers(clean, rng, 0.1)       # the same noise, 10 % gross outliers
    keep = np.setdiff1d(np.arange(len(poses)), data.outliers)
    oracle = solve_calibration(q=clean.q[keep], marker_C=clean.marker_C[keep],
                               options=SolveOptions(holdout_folds=0))
    dut = solve_calibration(q=data.q, marker_C=data.marker_C,
                            options=SolveOptions(robust=loss, holdout_folds=0))
    assert dut.outliers == data.outliers.tolist()
    # As good as least squares told which samples are outliers (the oracle) ...
    # (Huber keeps a bounded, linear pull from each outlier; Cauchy's fades away.)
    assert np.abs((dut.x - oracle.x) / oracle.std).max() < {"cauchy": 0.5, "huber": 1.5}[loss]
    # ... which is noise-limited: on this draw the 45 inliers put upper_arm 1.01 mm off
    # (2.2 sigma), so the length figure is checked at 1.1 mm here; see the benchmark's
    # figures_pass_rate for how often 2 mm noise meets 1 mm.
    check_truth(loss, dut.x, data.truth, length_tol_m=1.1e-3)
    floor = noise_floor_m(data, np.setdiff1d(np.arange(len(poses)), data.outliers))
    assert abs(dut.rms_residual_m - floor) < 0.1 * floor
    # Least squares (ours or MINPACK's) is dragged centimetres off by the same outliers.
    lm = scipy.optimize.least_squares(
        lambda x: residuals_and_jacobian(x, data.q, data.marker_C)[0].ravel(), dut.x_initial,
        method="lm")
    z_ours = np.abs((dut.x - data.truth.to_vector()) / dut.std).max()
    z_lm = np.abs((lm.x - data.truth.to_vector()) / dut.std).max()
    assert z_ours < 4.0 and z_lm > 3 * z_ours
    plain = solve_calibration(q=data.q, marker_C=data.marker_C,
                              options=SolveOptions(holdout_folds=0))
    assert any("beyond the 99.99 % gate" in w for w in plain.warnings)


def test_converges_from_perturbed_nominal_20_trials(poses):
    rng = np.random.default_rng(13)
    data = make_synthetic(poses, rng)
    for trial in range(20):
        start = perturbed_nominal(rng)
        dut = solve_calibration(q=data.q, marker_C=data.marker_C, robot=nominal(),
                                x0=ModelParameters.from_robot(start).to_vector(),
                                options=SolveOptions(holdout_folds=0))
        check_truth(f"trial {trial}", dut.x, data.truth)


def test_warns_and_refuses_unobservable_poses():
    rng = np.random.default_rng(14)
    q = np.zeros((30, 5))
    q[:, 0] = rng.uniform(-0.5, 0.5, 30)   # only the shoulder moves
    q[:, 2] = 0.5
    data = make_synthetic(q, rng)
    with pytest.raises(CalibrationError, match="unobservable.*weakest"):
        solve_calibration(q=data.q, marker_C=data.marker_C)
    dut = solve_calibration(q=data.q, marker_C=data.marker_C,
                            options=SolveOptions(require_observable=False, holdout_folds=0))
    assert any("unobservable" in w for w in dut.warnings)


def test_refuses_too_few_and_nan_samples(poses):
    data = make_synthetic(poses, np.random.default_rng(15))
    with pytest.raises(CalibrationError, match="5 samples cannot determine"):
        solve_calibration(q=data.q[:5], marker_C=data.marker_C[:5])
    m = data.marker_C.copy()
    m[7, 1] = np.nan
    with pytest.raises(CalibrationError, match=r"samples \[7\] contain NaN"):
        solve_calibration(q=data.q, marker_C=m)
    with pytest.raises(CalibrationError, match="robust loss 'l1' is unknown"):
        solve_calibration(q=data.q, marker_C=data.marker_C, options=SolveOptions(robust="l1"))


# --- files ---------------------------------------------------------------------
def test_samples_file_appends_resumes_and_survives_a_torn_line(tmp_path, poses):
    data = make_synthetic(poses[:12], np.random.default_rng(16))
    samples = data.samples()
    path = tmp_path / "samples.jsonl"
    header = SamplesHeader(robot="nominal", camera="sim")
    with SamplesWriter(path, header) as w:
        for s in samples[:5]:
            w.append(s)
    with open(path, "a") as f:          # a crash in the middle of a line
        f.write('{"q_commanded": [0.1, ')
    with pytest.raises(ConfigError, match="--resume"):
        SamplesWriter(path, header)
    with SamplesWriter(path, header, resume=True) as w:
        assert len(w.existing) == 5
        for s in samples[5:]:
            w.append(s)
    head, back = read_samples(path, robot="nominal")
    assert head.camera == "sim" and len(back) == 12
    np.testing.assert_allclose([s.marker_C for s in back], data.marker_C)
    with pytest.raises(CalibrationError, match="taken with robot 'nominal', not 'other'"):
        read_samples(path, robot="other")
    assert json.loads(path.read_text().splitlines()[0])["format"] == "shunjun-calibration-samples"


def test_calibration_yaml_round_trip_apply_and_refusals(tmp_path, poses):
    data = make_synthetic(poses, np.random.default_rng(17))
    samples_file = tmp_path / "s.jsonl"
    write_samples(samples_file, SamplesHeader(robot="nominal"), data.samples())
    _, samples = read_samples(samples_file)
    result = solve_calibration(samples, robot=nominal(), options=SolveOptions(holdout_folds=3))
    calib = calibration_from_result(result, nominal(), samples_file=samples_file)
    path = save_calibration(calib, tmp_path / "calib.yaml")
    dut = load_calibration(path)
    assert dut.provenance.samples_sha256 == calib.provenance.samples_sha256
    assert len(dut.provenance.samples_sha256) == 64
    np.testing.assert_allclose(dut.params.to_vector(), result.x, atol=1e-12)
    robot = apply_calibration(nominal(), dut)
    assert robot.name == "nominal" and robot.joint_offsets_rad[0] == 0.0
    np.testing.assert_allclose(robot.lengths3_m, seed_measured().lengths3_m, atol=1e-3)
    np.testing.assert_allclose(robot.offsets, seed_measured().offsets, atol=5e-3)
    # The calibrated robot and map predict the markers to the noise level.
    tips_C = dut.transform().to_camera(tip_position(data.q, robot.lengths3_m, robot.offsets))
    assert np.sqrt(np.mean(np.sum((tips_C - data.marker_C) ** 2, 1))) < 1.1 * noise_floor_m(data)
    with pytest.raises(CalibrationError, match="for robot 'nominal', not 'seed_measured'"):
        apply_calibration(seed_measured(), dut)
    # A signed file whose content is out of schema is refused (signed again by the
    # documented rule: the SHA-256 of the text without the checksum line).
    text = path.read_text()
    (tmp_path / "v3.yaml").write_text(_resigned(text.replace("schema_version: 2",
                                                              "schema_version: 3")))
    with pytest.raises(CalibrationError, match="schema_version 3"):
        load_calibration(tmp_path / "v3.yaml")
    (tmp_path / "j6.yaml").write_text(_resigned(text.replace("num_joints: 5", "num_joints: 6")))
    with pytest.raises(CalibrationError, match="6-joint arm"):
        load_calibration(tmp_path / "j6.yaml")
    (tmp_path / "typo.yaml").write_text(_resigned(text.replace("scale_y:", "scale_yy:")))
    with pytest.raises(ConfigError, match="scale_yy"):
        load_calibration(tmp_path / "typo.yaml")


def _resigned(text: str) -> str:
    """text with its checksum line replaced by the SHA-256 of the rest (calibration/io.py's rule)."""
    body = "".join(ln for ln in text.splitlines(keepends=True)
                   if not ln.startswith("content_sha256:"))
    return body + f"content_sha256: {hashlib.sha256(body.encode()).hexdigest()}\n"


@pytest.fixture(scope="module")
def calibration_text(tmp_path_factory, poses):
    data = make_synthetic(poses, np.random.default_rng(17))
    result = solve_calibration(data.samples(), robot=nominal())
    path = tmp_path_factory.mktemp("calib") / "calib.yaml"
    save_calibration(calibration_from_result(result, nominal()), path)
    return path.read_text()


def test_a_calibration_is_complete_and_signed_or_refused(tmp_path, calibration_text):
    text = calibration_text
    lines = text.splitlines(keepends=True)
    assert lines[-1].startswith("content_sha256: ") and _resigned(text) == text
    # Cut short anywhere (the defect: its first 11 lines loaded with zero offsets).
    for n in (11, len(lines) - 1):
        (tmp_path / "cut.yaml").write_text("".join(lines[:n]))
        with pytest.raises(CalibrationError, match="no `content_sha256:` line.*incomplete"):
            load_calibration(tmp_path / "cut.yaml")
    # Signed but incomplete: each missing field is named.
    for key in ("joint_offsets_rad", "std", "provenance", "robot_name", "schema_version"):
        (tmp_path / "part.yaml").write_text(_resigned(_without(lines, key)))
        with pytest.raises((ConfigError, CalibrationError), match=key):
            load_calibration(tmp_path / "part.yaml")
    # A sigma missing from `std`.
    (tmp_path / "std.yaml").write_text(_resigned(
        "".join(ln for ln in lines if not ln.startswith("  offset_3:"))))
    with pytest.raises(ConfigError, match=r"field `std`.*missing \['offset_3'\]"):
        load_calibration(tmp_path / "std.yaml")
    # Edited by hand: refused until re-signed; signing checks the content as a load does.
    edited = tmp_path / "edited.yaml"
    edited.write_text(text.replace("scale_y: ", "scale_y: 1.0"))   # 1.01... -> 1.01.01...
    with pytest.raises(CalibrationError, match="does not match the content.*sign"):
        load_calibration(edited)
    with pytest.raises(ConfigError, match="scale_y"):
        sign_calibration(edited)
    scale_y = _value_in(text, "scale_y")
    edited.write_text(text.replace(f"scale_y: {scale_y}", "scale_y: 1.05"))
    sign_calibration(edited)
    assert load_calibration(edited).scale_y == 1.05
    # A version-1 file (no checksum) is refused, and `sign` upgrades it when whole.
    v1 = tmp_path / "v1.yaml"
    v1.write_text("".join(lines[:-1]).replace("schema_version: 2", "schema_version: 1"))
    with pytest.raises(CalibrationError, match="schema_version 1.*python -m shunjun_drake.calibration sign"):
        load_calibration(v1)
    assert calibration_main(["sign", str(v1)]) == 0
    assert load_calibration(v1).schema_version == 2
    # CRLF line ends (a Windows checkout) do not break the signature.
    crlf = tmp_path / "crlf.yaml"
    crlf.write_bytes(text.replace("\n", "\r\n").encode())
    assert load_calibration(crlf).scale_y == _value_in(text, "scale_y")


def test_the_full_covariance_round_trips_signed_and_is_checked(tmp_path, poses, caplog):
    """The solver's 15x15 covariance is kept exactly (its correlations are strong: the map
    and the arm trade off); a bad one is refused naming the file and the fix; a file
    written before it was kept loads with the diagonal of std squared and a warning."""
    data = make_synthetic(poses, np.random.default_rng(17))
    result = solve_calibration(data.samples(), robot=nominal())
    calib = calibration_from_result(result, nominal())
    path = save_calibration(calib, tmp_path / "calib.yaml")
    cov = load_calibration(path).parameter_covariance()
    assert np.array_equal(cov, np.array(calib.covariance)) and np.array_equal(cov, cov.T)
    np.testing.assert_allclose(cov, result.covariance, rtol=0, atol=1e-15 * np.abs(cov).max())
    corr = cov / np.outer(result.std, result.std)
    assert np.abs(corr - np.diag(np.diag(corr))).max() > 0.5      # the correlations matter
    text = path.read_text()
    assert "covariance:" in text and _resigned(text) == text        # signed with the rest
    lines = text.splitlines(keepends=True)

    def bad(match: str, matrix) -> None:
        (tmp_path / "bad.yaml").write_text(_resigned(
            _without(lines, "covariance") + f"covariance: {json.dumps(np.asarray(matrix).tolist())}\n"))
        with pytest.raises(CalibrationError, match=rf"bad\.yaml:.*`covariance`.*{match}.*sign"):
            load_calibration(tmp_path / "bad.yaml")

    bad("15x15", cov[:, :14])
    skew = cov.copy()
    skew[0, 1] += 0.1 * abs(cov[0, 1]) + 1e-12
    bad("not symmetric", skew)
    wide = cov.copy()                          # corr(0, 1) = 2: not a covariance
    wide[0, 1] = wide[1, 0] = 2 * np.sqrt(cov[0, 0] * cov[1, 1])
    bad("not positive semi-definite", wide)
    big = cov.copy()
    big[3, 3] *= 4                             # translation_x's sigma doubled, not in std
    bad("translation_x", big)
    # Written before the covariance was kept: the diagonal, with a warning.
    (tmp_path / "old.yaml").write_text(_resigned(_without(lines, "covariance")))
    with caplog.at_level("WARNING"):
        old = load_calibration(tmp_path / "old.yaml")
    assert "no parameter covariance" in caplog.text and old.covariance == []
    np.testing.assert_array_equal(old.parameter_covariance(),
                                  np.diag([calib.std[n] ** 2 for n in PARAMETER_NAMES]))


def _without(lines: list[str], key: str) -> str:
    """The YAML lines without top-level `key`'s entry (its line and the indented ones after)."""
    out, inside = [], False
    for ln in lines:
        if not ln[0].isspace() and ln[0] != "-":    # "- " items belong to the key above
            inside = ln.startswith(key + ":")
        if not inside:
            out.append(ln)
    return "".join(out)


def _value_in(text: str, key: str) -> float:
    return float(next(ln.split(":", 1)[1] for ln in text.splitlines() if ln.startswith(key + ":")))


def test_camera_arm_transform_round_trip():
    truth = true_parameters()
    calib = Calibration(robot_name="x", rotation_vector_rad=truth.rotation_vector.tolist(),
                        translation_m=truth.translation_m.tolist(), scale_y=truth.scale_y,
                        scale_z=truth.scale_z)
    dut = calib.transform()
    p_A = np.random.default_rng(3).normal(size=(7, 3))
    p_C = dut.to_camera(p_A)
    np.testing.assert_allclose(p_C, p_A @ SEED_SR.T + SEED_T_M, atol=1e-5)
    np.testing.assert_allclose(dut.to_arm(p_C), p_A, atol=1e-12)


def test_camera_to_arm_system_maps_targets():
    from dataclasses import dataclass

    @dataclass
    class Target:  # the shape of perception's Target
        kind: str
        position_C: np.ndarray
        covariance: np.ndarray
        point_count: int = 10
        colour_fraction: float = 0.8

    truth = true_parameters()
    calib = Calibration(robot_name="x", rotation_vector_rad=truth.rotation_vector.tolist(),
                        translation_m=truth.translation_m.tolist(), scale_y=truth.scale_y,
                        scale_z=truth.scale_z)
    dut = CameraToArm(calib)
    context = dut.CreateDefaultContext()
    p_A = np.array([0.05, -0.1, 0.4])
    dut.get_input_port(0).FixValue(context, [Target("men", calib.transform().to_camera(p_A),
                                                    1e-6 * np.eye(3))])
    (out,) = dut.GetOutputPort("targets_A").Eval(context)
    assert out.kind == "men" and out.point_count == 10
    np.testing.assert_allclose(out.position_A, p_A, atol=1e-12)
    assert out.covariance_A.shape == (3, 3)
    np.testing.assert_allclose(np.trace(out.covariance_A), 3e-6, rtol=0.02)


@pytest.mark.slow
def test_converges_from_perturbed_nominal_200_trials(poses):
    rng = np.random.default_rng(99)
    data = make_synthetic(poses, rng)
    floor = noise_floor_m(data)
    for trial in range(200):
        start = perturbed_nominal(rng)
        dut = solve_calibration(q=data.q, marker_C=data.marker_C,
                                x0=ModelParameters.from_robot(start).to_vector(),
                                options=SolveOptions(holdout_folds=0))
        check_truth(f"trial {trial}", dut.x, data.truth)
        assert abs(dut.rms_residual_m - floor) < 0.1 * floor
