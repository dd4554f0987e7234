"""`shunjun calibrate`: synthetic samples -> solve -> calibration YAML, report and Meshcat page."""

import json

import numpy as np
import pytest

from shunjun_drake.calibration import CalibrationSample, load_calibration, read_samples, write_samples
from shunjun_drake.calibration.model import ModelParameters
from shunjun_drake.cli import main
from shunjun_drake.errors import CalibrationError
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


def test_synth_replaces_a_samples_file_only_with_force(tmp_path, capsys):
    samples = tmp_path / "samples.jsonl"
    assert main(["calibrate", "synth", "-o", str(samples), "-n", "30"]) == 0
    before = samples.read_bytes()
    assert main(["calibrate", "synth", "-o", str(samples), "-n", "20"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "-o/--output" in err and "--force" in err
    assert samples.read_bytes() == before
    assert main(["calibrate", "synth", "-o", str(samples), "-n", "20", "--force"]) == 0
    assert len(read_samples(samples)[1]) == 20
    assert [p.name for p in tmp_path.iterdir()] == ["samples.jsonl"]  # no temporary left


def test_write_samples_keeps_the_old_file_when_writing_fails(tmp_path):
    samples = tmp_path / "samples.jsonl"
    main(["calibrate", "synth", "-o", str(samples), "-n", "10"])
    before = samples.read_bytes()
    header, good = read_samples(samples)
    bad = CalibrationSample(q_commanded=[0.0] * 5, q_measured=[0.0] * 5, marker_C=[0.0, 0.0])
    with pytest.raises(CalibrationError, match="marker_C"):
        write_samples(samples, header, good[:5] + [bad])
    assert samples.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["samples.jsonl"]


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """`calibrate collect -n 10` on the simulated station. Pose 5 never settles (the
    wrist servo comes to rest on the stand's shoulder servo), so it is skipped."""
    out = tmp_path_factory.mktemp("collect") / "samples.jsonl"
    assert main(["calibrate", "collect", "-o", str(out), "-n", "10"]) == 0
    return out


def _cut(collected, path, after_pose, *, drop_index=False):
    """The file as a crash right after `after_pose` left it (optionally in the older
    format, without pose indices)."""
    lines = collected.read_text().splitlines()
    kept = [lines[0]]
    for line in lines[1:]:
        sample = json.loads(line)
        if sample["pose_index"] <= after_pose:
            if drop_index:
                del sample["pose_index"]
            kept.append(json.dumps(sample))
    path.write_text("\n".join(kept) + "\n")
    return path


def test_collect_resumes_after_a_skipped_pose_at_the_next_pose(collected, tmp_path):
    _, full = read_samples(collected)
    indices = [s.pose_index for s in full]
    assert 5 not in indices and indices == sorted(indices) and len(indices) >= 8
    part = _cut(collected, tmp_path / "part.jsonl", after_pose=6)
    assert main(["calibrate", "collect", "-o", str(part), "-n", "10", "--resume"]) == 0
    _, resumed = read_samples(part)
    # Each pose once: 6 is not taken again (the sample count, 6, is not the pose index).
    assert [s.pose_index for s in resumed] == indices
    q = [tuple(s.q_commanded) for s in resumed]
    assert len(set(q)) == len(q) and q == [tuple(s.q_commanded) for s in full]


def test_collect_resumes_an_older_file_and_refuses_other_poses(collected, tmp_path, capsys):
    old = _cut(collected, tmp_path / "old.jsonl", after_pose=8, drop_index=True)
    assert main(["calibrate", "collect", "-o", str(old), "-n", "10", "--resume"]) == 0
    _, resumed = read_samples(old)
    assert [s.pose_index for s in resumed][-1] == 9  # matched by angles, then pose 9 only
    assert len(resumed) == len(read_samples(collected)[1])
    before = old.read_bytes()
    assert main(["calibrate", "collect", "-o", str(old), "-n", "10", "--seed", "1",
                 "--resume"]) == 1
    err = capsys.readouterr().err
    assert "not taken at one of these 10 poses" in err and "--seed" in err
    assert old.read_bytes() == before
