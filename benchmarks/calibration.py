"""Benchmark: our Drake calibration solver against MINPACK's Levenberg-Marquardt.

On identical synthetic data (50 D-optimal poses, 2 mm marker noise, the
seed's true robot and camera map), in the same run:

* solve time (median) of ours (SNOPT on the whitened MathematicalProgram)
  and of scipy.optimize.least_squares(method="lm") from the same start;
* RMS residuals and parameter errors against the truth;
* convergence over random initial perturbations of the ruler model;
* with 10 % gross outliers: ours with the Cauchy loss against MINPACK.

Prints one JSON line last.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import scipy.optimize

from shunjun_drake.calibration import SolveOptions, generate_poses, solve_calibration
from shunjun_drake.calibration.model import ModelParameters, predict, residuals_and_jacobian
from shunjun_drake.calibration.synthetic import add_outliers, make_synthetic
from shunjun_drake.robot import nominal


def minpack(q, m, x0):
    t0 = time.perf_counter()
    sol = scipy.optimize.least_squares(
        lambda x: residuals_and_jacobian(x, q, m)[0].ravel(), x0,
        jac=lambda x: residuals_and_jacobian(x, q, m)[1].reshape(-1, 15), method="lm")
    return sol.x, time.perf_counter() - t0


def rms(x, q, m, keep=None):
    r = np.linalg.norm(predict(x, q) - m, axis=1)
    r = r if keep is None else r[keep]
    return float(np.sqrt(np.mean(r**2)))


def errors(x, truth):
    e = x - truth.to_vector()
    R_err = ModelParameters.from_vector(x).rotation @ truth.rotation.T
    angle = np.degrees(np.arccos(np.clip((np.trace(R_err) - 1) / 2, -1, 1)))
    return {"length_mm": float(np.abs(e[8:11]).max() * 1e3),
            "offset_rad": float(np.abs(e[11:15]).max()),
            "translation_mm": float(np.abs(e[3:6]).max() * 1e3),
            "rotation_deg": float(angle)}


def meets(err, rms_m, floor_m):
    return (err["length_mm"] < 1.0 and err["offset_rad"] < 0.005 and err["translation_mm"] < 2.0
            and err["rotation_deg"] < 0.3 and abs(rms_m - floor_m) < 0.1 * floor_m)


def perturbed_start(rng):
    start = nominal().replace(
        upper_arm_m=0.117 + rng.uniform(-0.02, 0.02), lower_arm_m=0.121 + rng.uniform(-0.02, 0.02),
        wrist_to_tip_m=0.337 + rng.uniform(-0.02, 0.02),
        joint_offsets_rad=[0.0, *rng.uniform(-0.1, 0.1, 4)])
    return ModelParameters.from_robot(start).to_vector()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200, help="random initial perturbations")
    ap.add_argument("--repeats", type=int, default=20, help="timing repeats")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--realisations", type=int, default=20, help="noise draws for the pass rate")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    poses = generate_poses(50, rng=np.random.default_rng(args.seed), candidates=8000)
    data = make_synthetic(poses.q, rng)
    floor = rms(data.truth.to_vector(), data.q, data.marker_C)
    opts = SolveOptions(holdout_folds=0)

    ours_t, lm_t = [], []
    for _ in range(args.repeats):
        res = solve_calibration(q=data.q, marker_C=data.marker_C, options=opts)
        ours_t.append(res.solve_time_s)
        x_lm, t = minpack(data.q, data.marker_C, res.x_initial)
        lm_t.append(t)
    ours_rms, lm_rms = res.rms_residual_m, rms(x_lm, data.q, data.marker_C)
    print(f"clean: ours {np.median(ours_t) * 1e3:.1f} ms, RMS {ours_rms * 1e3:.3f} mm; "
          f"MINPACK {np.median(lm_t) * 1e3:.1f} ms, RMS {lm_rms * 1e3:.3f} mm; "
          f"noise floor {floor * 1e3:.3f} mm")
    err = errors(res.x, data.truth)
    print("clean parameter errors:", {k: round(v, 4) for k, v in err.items()})

    ok = ok_lm = 0
    trial_rng = np.random.default_rng(args.seed + 1)
    t0 = time.perf_counter()
    for trial in range(args.trials):
        x0 = perturbed_start(trial_rng)
        r = solve_calibration(q=data.q, marker_C=data.marker_C, x0=x0, options=opts)
        ok += meets(errors(r.x, data.truth), r.rms_residual_m, floor)
        x_lm, _ = minpack(data.q, data.marker_C, r.x_initial)
        ok_lm += meets(errors(x_lm, data.truth), rms(x_lm, data.q, data.marker_C), floor)
        if (trial + 1) % 50 == 0:
            print(f"convergence: {trial + 1}/{args.trials} trials, ours {ok}, MINPACK {ok_lm} "
                  f"({time.perf_counter() - t0:.1f} s)", flush=True)

    # Accuracy is noise-limited: how often do fresh 2 mm noise draws meet the figures?
    passes = 0
    for _ in range(args.realisations):
        d = make_synthetic(poses.q, rng)
        r = solve_calibration(q=d.q, marker_C=d.marker_C, options=opts)
        passes += meets(errors(r.x, d.truth), r.rms_residual_m,
                        rms(d.truth.to_vector(), d.q, d.marker_C))
    print(f"figures met on {passes}/{args.realisations} fresh noise realisations")

    # The same data with 10 % of its markers replaced by gross outliers.
    out_data = add_outliers(data, rng, 0.1)
    keep = np.setdiff1d(np.arange(len(poses.q)), out_data.outliers)
    rob_t = []
    for _ in range(max(args.repeats // 2, 1)):
        rob = solve_calibration(q=out_data.q, marker_C=out_data.marker_C,
                                options=SolveOptions(robust="cauchy", holdout_folds=0))
        rob_t.append(rob.solve_time_s)
    x_lm_out, _ = minpack(out_data.q, out_data.marker_C, rob.x_initial)
    rob_err, lm_out_err = errors(rob.x, out_data.truth), errors(x_lm_out, out_data.truth)
    out_floor = rms(out_data.truth.to_vector(), out_data.q, out_data.marker_C, keep)
    print(f"outliers {out_data.outliers.tolist()}: ours (cauchy) found {rob.outliers}, "
          f"errors {rob_err}; MINPACK errors {lm_out_err}")

    ours_ms, lm_ms = float(np.median(ours_t) * 1e3), float(np.median(lm_t) * 1e3)
    figures = {
        "solve_median_ms": round(ours_ms, 2),
        "minpack_median_ms": round(lm_ms, 2),
        "solve_time_ratio": round(ours_ms / lm_ms, 2),
        "robust_solve_median_ms": round(float(np.median(rob_t) * 1e3), 2),
        "rms_mm": round(ours_rms * 1e3, 4),
        "minpack_rms_mm": round(lm_rms * 1e3, 4),
        "rms_difference_mm": round(abs(ours_rms - lm_rms) * 1e3, 6),
        "noise_floor_mm": round(floor * 1e3, 4),
        "rms_to_floor_ratio": round(ours_rms / floor, 4),
        "length_error_mm": round(err["length_mm"], 4),
        "offset_error_rad": round(err["offset_rad"], 5),
        "translation_error_mm": round(err["translation_mm"], 4),
        "rotation_error_deg": round(err["rotation_deg"], 4),
        "convergence_rate": ok / args.trials,
        "minpack_convergence_rate": ok_lm / args.trials,
        "trials": args.trials,
        "pose_condition_number": round(poses.condition_number, 2),
        "outliers_max_length_error_mm": round(rob_err["length_mm"], 4),
        "minpack_outliers_max_length_error_mm": round(lm_out_err["length_mm"], 4),
        "outliers_length_error_ratio": round(lm_out_err["length_mm"] / rob_err["length_mm"], 2),
        "outliers_translation_error_mm": round(rob_err["translation_mm"], 4),
        "minpack_outliers_translation_error_mm": round(lm_out_err["translation_mm"], 4),
        "outliers_rms_mm": round(rob.rms_residual_m * 1e3, 4),
        "outliers_noise_floor_mm": round(out_floor * 1e3, 4),
        "outliers_found": rob.outliers == out_data.outliers.tolist(),
        "outliers_meet_figures": bool(meets(rob_err, rob.rms_residual_m, out_floor)),
        "figures_pass_rate": passes / args.realisations,
    }
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
