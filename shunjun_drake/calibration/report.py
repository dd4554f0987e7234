"""Calibration reports: residual plots (PNG), a text summary and a Meshcat view."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from shunjun_drake.atomic import atomic_path, write_text
from shunjun_drake.calibration.model import PARAMETER_NAMES, predict
from shunjun_drake.calibration.solver import CalibrationResult

log = logging.getLogger(__name__)

#: The files `write_report` writes into its folder.
REPORT_FILES = ("residuals.png", "report.txt", "report.json")


def plot_residuals(result: CalibrationResult, path: str | Path) -> Path:
    """Per-sample residual norms before and after calibration, as a PNG (Agg backend)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(result.residuals_m)
    idx = np.arange(n)
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax0.bar(idx, result.initial_residuals_m * 1e3, color="tab:gray")
    ax0.set_ylabel("before [mm]")
    ax0.set_title(f"initial model (R, t rigid-fitted): mean {result.initial_residuals_m.mean() * 1e3:.1f} mm")
    colours = ["tab:red" if i in result.outliers else "tab:blue" for i in idx]
    ax1.bar(idx, result.residuals_m * 1e3, color=colours)
    ax1.axhline(result.rms_residual_m * 1e3, color="k", lw=0.8, ls="--", label="RMS (inliers)")
    ax1.set_ylabel("after [mm]")
    ax1.set_xlabel("sample")
    title = (f"calibrated: mean {result.mean_residual_m * 1e3:.2f} mm, RMS "
             f"{result.rms_residual_m * 1e3:.2f} mm")
    if result.outliers:
        title += f", outliers (red) {result.outliers}"
        ax1.set_ylim(0, max(4 * result.max_residual_m * 1e3, 1.0))
    ax1.set_title(title)
    ax1.legend(loc="upper right")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def summary(result: CalibrationResult) -> dict:
    """The figures of a calibration as a JSON-friendly dict (mm only in *_mm names)."""
    return {
        "initial_mean_mm": float(result.initial_residuals_m.mean() * 1e3),
        "mean_mm": result.mean_residual_m * 1e3, "rms_mm": result.rms_residual_m * 1e3,
        "max_mm": result.max_residual_m * 1e3,
        "holdout_rms_mm": None if result.holdout_rms_m is None else result.holdout_rms_m * 1e3,
        "condition_number": result.condition_number, "outliers": result.outliers,
        "solve_time_ms": result.solve_time_s * 1e3, "warnings": result.warnings,
        "parameters": {e.name: {"value": e.value, "std": e.std, "unit": e.unit}
                       for e in result.estimates()},
        "residuals_mm": (result.residuals_m * 1e3).round(4).tolist(),
        "initial_residuals_mm": (result.initial_residuals_m * 1e3).round(4).tolist(),
    }


def text_report(result: CalibrationResult) -> str:
    lines = [result.table(), "",
             f"residuals: initial mean {result.initial_residuals_m.mean() * 1e3:.2f} mm -> "
             f"mean {result.mean_residual_m * 1e3:.2f} mm, RMS {result.rms_residual_m * 1e3:.2f}"
             f" mm, max {result.max_residual_m * 1e3:.2f} mm"]
    if result.holdout_rms_m is not None:
        lines.append(f"hold-out RMS {result.holdout_rms_m * 1e3:.2f} mm")
    lines.append(f"condition number {result.condition_number:.1f}; solve "
                 f"{result.solve_time_s * 1e3:.1f} ms ({result.solver})")
    if result.outliers:
        lines.append(f"outliers (down-weighted by {result.robust}): {result.outliers}")
    strong = [(PARAMETER_NAMES[i], PARAMETER_NAMES[j], result.correlation[i, j])
              for i in range(15) for j in range(i + 1, 15) if abs(result.correlation[i, j]) > 0.9]
    for a, b, c in strong:
        lines.append(f"strong correlation {a} / {b}: {c:+.3f}")
    lines += [f"warning: {w}" for w in result.warnings]
    return "\n".join(lines)


def write_report(result: CalibrationResult, folder: str | Path) -> list[Path]:
    """residuals.png, report.txt and report.json (REPORT_FILES) in `folder`, each written
    whole."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    png, txt, js = (folder / name for name in REPORT_FILES)
    with atomic_path(png) as tmp:
        plot_residuals(result, tmp)
    write_text(txt, text_report(result) + "\n")
    write_text(js, json.dumps(summary(result), indent=1))
    return [png, txt, js]


def show_in_meshcat(meshcat, result: CalibrationResult, q: np.ndarray, marker_C: np.ndarray,
                    *, prefix: str = "calibration", X_WA=None) -> None:
    """Measured markers (green; outliers red) against predicted tips (blue), in the arm frame.

    Measured camera points are mapped into A with the calibrated map, so the
    short grey segments are the residuals. ``X_WA`` (a RigidTransform, e.g.
    scene.X_WA) places the arm frame in the viewer's world.
    """
    from pydrake.geometry import Rgba, Sphere
    from pydrake.math import RigidTransform

    p = result.params
    measured_A = (np.asarray(marker_C) - p.translation_m) @ (p.rotation.T / p.scale[None, :]).T
    predicted_C = predict(result.x, q)
    predicted_A = (predicted_C - p.translation_m) @ (p.rotation.T / p.scale[None, :]).T
    meshcat.Delete(prefix)
    if X_WA is not None:
        meshcat.SetTransform(prefix, X_WA)
    for i, (m, t) in enumerate(zip(measured_A, predicted_A)):
        colour = Rgba(0.9, 0.1, 0.1, 1) if i in result.outliers else Rgba(0.1, 0.8, 0.25, 1)
        meshcat.SetObject(f"{prefix}/measured/{i}", Sphere(0.004), colour)
        meshcat.SetTransform(f"{prefix}/measured/{i}", RigidTransform(m))
        meshcat.SetObject(f"{prefix}/predicted/{i}", Sphere(0.003), Rgba(0.1, 0.3, 0.9, 1))
        meshcat.SetTransform(f"{prefix}/predicted/{i}", RigidTransform(t))
    meshcat.SetLineSegments(f"{prefix}/residuals", np.asfortranarray(measured_A.T),
                            np.asfortranarray(predicted_A.T), 2.0, Rgba(0.4, 0.4, 0.4, 1))
