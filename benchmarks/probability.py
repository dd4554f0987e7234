"""Benchmark: are the planner's hit probabilities calibrated, and does ranking by them pay?

Over ``--situations`` situations x the four techniques (men, kote, do, tsuki: at least
1000 strikes by default), each situation draws a truth departing from what the robot
believes as the covariances say, seeded:

* the calibration: the 15 parameters' covariance is a real solve's (50 D-optimal
  poses, 2 mm marker noise, calibration/synthetic.py); the truth's parameters are
  the believed ones (the seed robot and camera map) plus a draw from it: the true
  arm's lengths and zero offsets, and the true camera map;
* the detection: the look sees the whole opponent off by one error drawn from the
  detector's covariance (``--detector-sigma-mm`` per axis in C; one error for the
  whole opponent, as the look fits it).

Where the truth stands (``--truth``):

* ``around`` (the default): the camera saw the opponent at the nominal placement, and the
  truth is drawn around what is seen: each target truly stands where its reading, less
  the detection error, maps through the true camera map (the judged opponent moved so
  that the struck target is there). The planner's model and its aim are the nominal
  ones. This is what the predictor assumes -- given what is seen, the truth departs
  from it as the covariances say (a flat prior on where the opponent stands, as in a
  bout);
* ``fixed``: the opponent always stands at the nominal placement and the belief is drawn
  around it (each strike planned in a PlanningModel moved to where the opponent is
  believed). With the errors inflated up to 40 times (σ of centimetres) the truth is
  then always the one comfortable placement, while a belief far from it makes the
  predictor expect the truth as far again: the predictions of the unusual beliefs (the
  middle deciles) come out pessimistic.

Both are inflated by one factor per situation (log-uniform in ``--inflate``), so
that the predicted probabilities spread over the deciles rather than all sit near 1.
Each strike is planned (try_plan_strike in the believed PlanningModel), given its
hit probability (planning/probability.py, the same inflated covariances; the
prediction's is zero: the opponent stands still), and judged honestly by a
simulation of its motion against the true geometry: a full MultibodyPlant contact
simulation per strike is too slow for a thousand, so the plan's servo commands
(every ``--command-period-s``) are run through the servo model (servo_model.py,
the rated speeds) and the resulting motion of the true arm (its lengths, its
offsets) is judged by hits_geometry.GeometryJudge against the true scene, as on
hardware in the loop (contacts up to the shinai's first touch of the opponent,
classify_strike). A strike the planner refuses is not struck (not counted in the
calibration; the selector counts it as no hit).

Figures: per decile of the predicted probability its strikes, mean predicted and
observed valid-hit rates; ``probability_calibration_error_max``, the largest
|observed - predicted| over the deciles holding at least ``--min-decile`` strikes
(the issue asks <= 0.05); ``brier``; and the strike selector over the same
situations: the valid-hit rate of ``choice: most_likely`` against ``uniform``
(strategy.choose_strike, the rules' four techniques allowed and every target seen).

    .venv/bin/python benchmarks/probability.py [--situations 272] [--workers 2] [--seed 0]
"""

import argparse
import dataclasses
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from shunjun_drake import scene  # noqa: E402
from shunjun_drake.calibration import generate_poses, solve_calibration  # noqa: E402
from shunjun_drake.calibration.model import ModelParameters  # noqa: E402
from shunjun_drake.calibration.synthetic import make_synthetic, true_parameters  # noqa: E402
from shunjun_drake.hits_geometry import GeometryJudge  # noqa: E402
from shunjun_drake.planning.model import PlanningModel  # noqa: E402
from shunjun_drake.planning.planner import try_plan_strike, warm_up  # noqa: E402
from shunjun_drake.planning.probability import (  # noqa: E402
    ProbabilityOptions,
    StrikeUncertainty,
    hit_probability,
)
from shunjun_drake.planning.strike import StrikeRequest, Unreachable  # noqa: E402
from shunjun_drake.robot import seed_measured  # noqa: E402
from shunjun_drake.rules import TECHNIQUE_TARGET, MatchRules  # noqa: E402
from shunjun_drake.servo_model import ServoDynamics, response  # noqa: E402
from shunjun_drake.strategy import choose_strike  # noqa: E402

TECHNIQUES = ("men", "kote", "do", "tsuki")
#: The judged motion runs this long past the middle of the plan (the servos lag) [s].
JUDGE_PAST_MIDDLE_S = 0.1
#: Sample step of the judged motion [s] (the simulated hit monitor's is 4 ms).
JUDGE_DT_S = 0.002

_W = {}   # the worker's model, judge cache and settings


def _init(args_dict, cov_cal):
    args = argparse.Namespace(**args_dict)
    robot = seed_measured()
    placement = scene.OpponentPlacement()
    model = PlanningModel(robot, opponent=placement)
    warm_up(model)
    _W.update(args=args, robot=robot, placement=placement, model=model, cov_cal=cov_cal,
              x_hat=true_parameters(robot).to_vector(),
              servo=ServoDynamics().validate(),
              options=ProbabilityOptions(samples=args.samples, seed=args.seed))


def _map(x):
    p = ModelParameters.from_vector(x)
    return p.SR, p.translation_m


def _situation(i: int) -> dict:
    """One situation: a truth drawn, every technique planned, predicted and judged."""
    w = _W
    args, robot, x_hat = w["args"], w["robot"], w["x_hat"]
    rng = np.random.default_rng([args.seed, i])
    lo, hi = np.log(args.inflate[0]), np.log(args.inflate[1])
    k = float(np.exp(rng.uniform(lo, hi)))
    cov_cal = k * k * w["cov_cal"]
    delta = rng.multivariate_normal(np.zeros(15), cov_cal, method="eigh")
    x_true = x_hat + delta
    truth = ModelParameters.from_vector(x_true)
    true_robot = dataclasses.replace(
        robot, upper_arm_m=float(truth.lengths3_m[0]), lower_arm_m=float(truth.lengths3_m[1]),
        wrist_to_tip_m=float(truth.lengths3_m[2]),
        joint_offsets_rad=[float(v) for v in truth.offsets5_rad])
    SR_t, t_t = _map(x_true)
    SR_b, t_b = _map(x_hat)
    cov_C = (k * args.detector_sigma_mm * 1e-3) ** 2 * np.eye(3)
    M_AC = np.linalg.inv(SR_b)
    # The look sees the whole opponent off by one detection error.
    noise_C = rng.multivariate_normal(np.zeros(3), cov_C)
    nominal = w["model"]
    placement = w["placement"]
    R_WA = nominal.X_WA.rotation().matrix()

    def moved(shift_A):
        dW = R_WA @ shift_A
        return dataclasses.replace(placement, distance_m=placement.distance_m + dW[0],
                                   lateral_m=placement.lateral_m + dW[1],
                                   height_m=placement.height_m + dW[2])

    kinds = ("men", "kote", "do")
    if args.truth == "fixed":
        # The opponent stands at the nominal placement; the camera sees it through the true
        # map, the planner puts it in A through the believed map (its model stands where it
        # is believed: it knows no more than the camera).
        seen = {kind: M_AC @ (SR_t @ nominal.target_centre_O_to_A(kind) + t_t + noise_C - t_b)
                for kind in kinds}
        model = PlanningModel(robot, opponent=moved(seen["men"]
                                                     - nominal.target_centre_O_to_A("men")))
        judges = dict.fromkeys(kinds, GeometryJudge(true_robot, opponent=placement))
    else:
        # The camera saw the opponent at the nominal placement; where it truly stands is the
        # point whose reading, through the true map and less the detection error, the believed
        # map puts there: the truth drawn around what is seen, as the predictor assumes.
        seen = {kind: nominal.target_centre_O_to_A(kind) for kind in kinds}
        model = PlanningModel(robot, opponent=placement)
        judges = {}
        for kind in kinds:
            reading = np.linalg.inv(M_AC) @ seen[kind] + t_b - noise_C
            true_A = np.linalg.solve(SR_t, reading - t_t)
            judges[kind] = GeometryJudge(true_robot, opponent=moved(true_A - seen[kind]))
    uncertainty = StrikeUncertainty(x_hat, cov_cal, M_AC @ cov_C @ M_AC.T)
    out = {"situation": i, "inflation": k, "strikes": {}}
    for technique in TECHNIQUES:
        plan = try_plan_strike(StrikeRequest(technique, list(seen[TECHNIQUE_TARGET[technique]])),
                               model=model)
        if isinstance(plan, Unreachable):
            out["strikes"][technique] = {"planned": False, "predicted": 0.0, "valid": False}
            continue
        p = hit_probability(model, plan, uncertainty, w["options"]).valid
        verdict = _judge(judges[TECHNIQUE_TARGET[technique]], plan, true_robot, technique)
        out["strikes"][technique] = {"planned": True, "predicted": p,
                                     "valid": verdict.valid, "result": verdict.result}
    return out


def _judge(judge, plan, true_robot, technique):
    """The plan's commands run through the servo model, judged on the true geometry."""
    servo, period = _W["servo"], _W["args"].command_period_s
    t_cmd = np.arange(0.0, plan.duration_s + 1e-9, period)
    q_cmd = np.asarray(plan.trajectory.vector_values(t_cmd)).T
    t = np.arange(0.0, 0.5 * plan.duration_s + JUDGE_PAST_MIDDLE_S, JUDGE_DT_S)
    q = np.stack([response(t, t_cmd, q_cmd[:, j], q_cmd[0, j], servo.speed_rad_s[j],
                           servo.acceleration_rad_s2[j], servo.delay_s[j])
                  for j in range(5)], axis=1)
    return judge.judge(t, q + np.asarray(true_robot.joint_offsets_rad),
                       [(technique, 0.0, float(t[-1]) + 1.0)])[0]


def _calibration_covariance(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = generate_poses(50, rng=rng, candidates=8000)
    data = make_synthetic(poses.q, rng)
    return solve_calibration(q=data.q, marker_C=data.marker_C).covariance


def _figures(results, args) -> dict:
    strikes = [s for r in results for s in r["strikes"].values() if s["planned"]]
    pred = np.array([s["predicted"] for s in strikes])
    obs = np.array([s["valid"] for s in strikes], float)
    deciles, worst = [], 0.0
    for d in range(10):
        inside = (pred >= d / 10) & ((pred < (d + 1) / 10) if d < 9 else (pred <= 1.0))
        n = int(inside.sum())
        row = {"decile": d, "strikes": n,
               "predicted": float(pred[inside].mean()) if n else None,
               "observed": float(obs[inside].mean()) if n else None}
        if n >= args.min_decile:
            row["error"] = abs(row["observed"] - row["predicted"])
            worst = max(worst, row["error"])
        deciles.append(row)
    rules = MatchRules(techniques=list(TECHNIQUES)).validate()
    rate = {}
    for choice in ("most_likely", "uniform"):
        rng = np.random.default_rng(args.seed)
        hits = []
        for r in results:
            s = r["strikes"]
            seen = {TECHNIQUE_TARGET[t]: t for t in TECHNIQUES}
            technique, _ = choose_strike(
                [], 0.0, seen, rules, rng, choice=choice,
                likelihood=lambda t, _target, s=s: s[t]["predicted"])
            hits.append(s[technique]["valid"])
        rate[choice] = float(np.mean(hits))
    by_result = {}
    for s in strikes:
        by_result[s["result"]] = by_result.get(s["result"], 0) + 1
    return {"strikes": len(strikes),
            "unplanned": sum(not s["planned"] for r in results for s in r["strikes"].values()),
            "valid_hit_rate": float(obs.mean()), "predicted_mean": float(pred.mean()),
            "results": by_result, "deciles": deciles,
            "probability_calibration_error_max": worst,
            "brier": float(np.mean((pred - obs) ** 2)),
            "selector_valid_rate_most_likely": rate["most_likely"],
            "selector_valid_rate_uniform": rate["uniform"],
            "selector_most_likely_vs_uniform": (rate["most_likely"] / rate["uniform"]
                                                if rate["uniform"] > 0 else None)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--situations", type=int, default=272,
                    help="situations, each striking the four techniques")
    ap.add_argument("--workers", type=int, default=2, help="processes (the machine's cores)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--samples", type=int, default=256, help="draws per hit probability")
    ap.add_argument("--inflate", type=float, nargs=2, default=(3.0, 40.0),
                    help="range of the per-situation inflation of every sigma (log-uniform)")
    ap.add_argument("--detector-sigma-mm", type=float, default=1.0,
                    help="the detector's sigma of a target's centre, per axis in C [mm]")
    ap.add_argument("--command-period-s", type=float, default=0.01,
                    help="the servo command period (the ICS bus's) [s]")
    ap.add_argument("--min-decile", type=int, default=50,
                    help="deciles with at least this many strikes count in the error")
    ap.add_argument("--truth", choices=("around", "fixed"), default="around",
                    help="around: the opponent seen at the nominal placement, the truth drawn "
                         "around it; fixed: the truth at the nominal placement, the belief "
                         "drawn around it")
    ap.add_argument("--verbose", action="store_true", help="a line per situation")
    args = ap.parse_args()
    t0 = time.perf_counter()
    cov_cal = _calibration_covariance(args.seed)
    settings = {k: v for k, v in vars(args).items()}
    results = []
    with ProcessPoolExecutor(args.workers, initializer=_init,
                             initargs=(settings, cov_cal)) as pool:
        for r in pool.map(_situation, range(args.situations), chunksize=4):
            results.append(r)
            if args.verbose:
                print(json.dumps(r), file=sys.stderr)
    out = {"benchmark": "probability", "situations": args.situations, "seed": args.seed,
           "samples": args.samples, "inflate": list(args.inflate),
           "detector_sigma_mm": args.detector_sigma_mm, "truth": args.truth,
           "calibration_std": np.sqrt(np.diag(cov_cal)).tolist(),
           **_figures(results, args), "wall_s": time.perf_counter() - t0}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
