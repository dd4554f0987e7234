"""The perception benchmark runs and ends with its JSON line (a few poses, no Open3D)."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_benchmark_prints_its_figures_last():
    out = subprocess.run([sys.executable, str(REPO / "benchmarks" / "perception.py"), "--poses",
                          "3", "--repeats", "1", "--no-open3d"], capture_output=True, text=True,
                         check=True, cwd=REPO, timeout=120).stdout
    result = json.loads(out.strip().splitlines()[-1])
    for key in ("detect_median_ms", "open3d_median_ms", "speedup_vs_open3d", "kdtree_median_ms",
                "centre_error_mm", "missed", "false_targets"):
        assert key in result
    assert result["frames"] == 3 and result["missed"] == 0 and result["false_targets"] == 0
    assert result["centre_error_mm"]["men"]["max"] <= 10.0


def test_opponents_benchmark_prints_its_figures_last():
    out = subprocess.run([sys.executable, str(REPO / "benchmarks" / "opponents.py"), "--members",
                          "2", "--placements", "1", "--repeats", "1"], capture_output=True,
                         text=True, check=True, cwd=REPO, timeout=180).stdout
    result = json.loads(out.strip().splitlines()[-1])
    for key in ("detected_rate", "centre_error_mm_median", "centre_error_mm_p95",
                "false_targets", "detect_median_ms", "frames_with_decoys"):
        assert key in result
    assert result["frames"] == 2 and result["members"] == 2
    assert result["detected_rate"] == 1.0 and result["false_targets"] == 0
    assert result["centre_error_mm_median"] <= 5.0 and result["centre_error_mm_p95"] <= 20.0
