"""`shunjun calibrate`: synthetic samples -> solve -> calibration YAML, report and Meshcat page."""

import json

import numpy as np
import pytest

from shunjun_drake.calibration import load_calibration, read_samples
from shunjun_drake.calibration.model import ModelParameters
from shunjun_drake.cli import main
from shunjun_drake.robot import seed_measured


def test_synth_then_solve_with_report(tmp_path, capsys):
    samples = tmp_path / "samples.jsonl"
    assert main(["calibrate", "synth", "-o", str(samples), "--outliers", "0.1", "--seed", "3"]) == 0
    out = tmp_path / "calib.yaml"
    report = tmp_path / "report"
    assert main(["calibrate", "solve", str(samples), "-o", str(out), "--robust", "cauchy",
                 "--report", str(report), "--folds", "3"]) == 0
    text = capsys.readouterr().out
    assert "outliers (down-weighted by cauchy)" in text
    calib = load_calibration(out)
    np.testing.assert_allclose([calib.upper_arm_m, calib.lower_arm_m, calib.wrist_to_tip_m],
                               seed_measured().lengths3_m, atol=1.5e-3)
    assert len(calib.provenance.outliers) == 5 and calib.provenance.rms_residual_m < 4e-3
    assert calib.provenance.holdout_rms_m > calib.provenance.rms_residual_m
    assert (report / "residuals.png").stat().st_size > 10_000
    figures = json.loads((report / "report.json").read_text())
    assert len(figures["residuals_mm"]) == 50 and figures["initial_mean_mm"] > 20


def test_solve_refuses_a_samples_file_of_another_robot(tmp_path, capsys):
    samples = tmp_path / "samples.jsonl"
    main(["calibrate", "synth", "-o", str(samples), "-n", "20"])
    assert main(["calibrate", "solve", str(samples), "-o", str(tmp_path / "c.yaml"),
                 "--robot", "seed_measured"]) == 1
    assert "taken with robot 'nominal', not 'seed_measured'" in capsys.readouterr().err
    assert not (tmp_path / "c.yaml").exists()


def test_meshcat_page(tmp_path):
    samples = tmp_path / "samples.jsonl"
    main(["calibrate", "synth", "-o", str(samples), "-n", "20"])
    html = tmp_path / "view.html"
    assert main(["calibrate", "solve", str(samples), "-o", str(tmp_path / "c.yaml"),
                 "--folds", "0", "--html", str(html)]) == 0
    page = html.read_text()
    assert page.startswith("<!DOCTYPE html>") or "<html" in page[:500]
    assert "calibration/measured" in page or len(page) > 100_000


@pytest.mark.slow
def test_sim_in_the_loop_collect_and_solve(tmp_path):
    """Drive the simulated station, record 50 poses, calibrate: <= 5 mm from > 150 mm."""
    from shunjun_drake.calibration import SolveOptions, samples_to_arrays, solve_calibration
    from shunjun_drake.calibration.model import predict
    from shunjun_drake.robot import nominal
    out = tmp_path / "sim.jsonl"
    # The simulated camera and the TargetDetector measure the marker.
    assert main(["calibrate", "collect", "--scenario", "diagrams/sim_camera.yaml", "-o", str(out),
                 "-n", "50"]) == 0
    header, samples = read_samples(out, robot="nominal")
    assert header.camera == "SimCamera"
    assert len(samples) >= 40
    q, m = samples_to_arrays(samples)
    seed_style = ModelParameters.from_robot(nominal()).to_vector()  # S R = I, t = 0
    assert np.linalg.norm(predict(seed_style, q) - m, axis=1).mean() > 0.150
    result = solve_calibration(samples, options=SolveOptions(robust="cauchy"))
    assert result.mean_residual_m <= 0.005
    np.testing.assert_allclose(result.params.lengths3_m, seed_measured().lengths3_m, atol=1.5e-3)
    np.testing.assert_allclose(result.params.offsets4_rad, seed_measured().offsets[1:],
                               atol=0.005)
