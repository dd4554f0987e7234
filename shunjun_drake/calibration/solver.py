"""Solve the 15-parameter calibration as a Drake MathematicalProgram.

The program has the 15 model parameters as decision variables, bounding
boxes around the ruler model, weak quadratic priors (the ruler's lengths with
their uncertainty), and one data cost: the sum over samples of a loss of the
squared marker residual. The data cost is a Python cost whose gradient comes
from the vectorised analytic Jacobian (model.residuals_and_jacobian): Drake
hands it AutoDiffXd values, it returns value and gradient chained through
``dx`` -- ~50x cheaper than evaluating forward kinematics in AutoDiffXd.

Why these steps:

* Initialisation: the camera pose is unknown, so R and t start from a
  closed-form rigid fit (Kabsch) of the initial model's tips to the markers;
  from there the full problem converges from the ruler model every time.
* Robust losses (Huber, Cauchy) sit inside the cost, with a scale schedule:
  least squares first, then the loss at a scale from the residuals' median,
  then at ~3 sigma of the inliers. Samples whose residual stays beyond the
  chi-square 99.99 % gate are named as outliers.
* Statistics: sigma^2 (J^T W J)^-1 at the optimum gives standard deviations and
  correlations; the column-normalised Jacobian's singular values flag
  parameters the poses do not determine; k-fold hold-out gives the error on
  samples the fit did not see.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue
from pydrake.solvers import IpoptSolver, MathematicalProgram, NloptSolver, SnoptSolver, SolverOptions

from shunjun_drake.calibration.model import (
    LENGTHS,
    NUM_PARAMETERS,
    OFFSETS,
    PARAMETER_NAMES,
    PARAMETER_UNITS,
    ROT,
    SCALE,
    TRANS,
    ModelParameters,
    kabsch,
    predict,
    residuals_and_jacobian,
    vector_from_rotation,
)
from shunjun_drake.calibration.samples import CalibrationSample, samples_to_arrays
from shunjun_drake.errors import CalibrationError
from shunjun_drake.robot import RobotParams, nominal

log = logging.getLogger(__name__)

#: chi-square(3) quantiles: median and 99.99 %, for a 3-D residual's norm^2.
_CHI2_3_MEDIAN = 2.366
_CHI2_3_GATE = 21.11

MIN_SAMPLES = 8          # below this the 15 parameters are barely determined
RECOMMENDED_SAMPLES = 20
ROBUST_LOSSES = ("huber", "cauchy")
SOLVERS = ("snopt", "ipopt", "nlopt")


@dataclass
class SolveOptions:
    """How to solve the calibration (SI units)."""

    # None for least squares, or "huber" / "cauchy".
    robust: str | None = None
    # Loss scale: residual norm where the robust loss starts to bend [m]; None = automatic.
    robust_scale_m: float | None = None
    # Expected marker noise per axis: scales the data cost against the priors [m].
    noise_m: float = 0.002
    # Ruler uncertainty of the lengths: the weak prior's sigma [m] and the box's half-width [m].
    length_prior_sigma_m: float = 0.03
    length_bound_m: float = 0.03
    # Zero offsets: weak prior sigma and bound [rad].
    offset_prior_sigma_rad: float = 0.2
    offset_bound_rad: float = 0.3
    # Scales s_y, s_z: bounds [-].
    scale_bounds: tuple[float, float] = (0.9, 1.1)
    # Translation bound: |t_i| <= this [m].
    translation_bound_m: float = 3.0
    # Start R, t from a closed-form rigid fit of the initial model's tips.
    rigid_init: bool = True
    # Drake solver: "snopt", "ipopt" or "nlopt".
    solver: str = "snopt"
    # k of the k-fold hold-out (0 turns it off).
    holdout_folds: int = 5
    # Refuse (instead of warn) when the poses leave a parameter unobservable.
    require_observable: bool = True
    # Condition number of the column-normalised Jacobian above which we warn / refuse.
    max_condition: float = 1.0e3

    def validate(self) -> "SolveOptions":
        if self.robust is not None and self.robust not in ROBUST_LOSSES:
            raise CalibrationError(f"robust loss {self.robust!r} is unknown; choose one of "
                                   f"{list(ROBUST_LOSSES)} or None for least squares")
        if self.solver not in SOLVERS:
            raise CalibrationError(f"solver {self.solver!r} is unknown; choose one of {list(SOLVERS)}")
        if not self.noise_m > 0:
            raise CalibrationError(f"noise_m = {self.noise_m} must be positive (metres)")
        return self


@dataclass
class ParameterEstimate:
    name: str
    value: float
    std: float
    unit: str


@dataclass
class CalibrationResult:
    """What the solve found and how well (SI units; *_m residuals in metres)."""

    x: np.ndarray                    # (15,) the solution, laid out as PARAMETER_NAMES
    x_initial: np.ndarray            # (15,) where the solve started (after the rigid fit)
    std: np.ndarray                  # (15,) standard deviations from sigma^2 (J^T W J)^-1
    covariance: np.ndarray           # (15, 15)
    correlation: np.ndarray          # (15, 15)
    residuals_m: np.ndarray          # (N,) per-sample residual norm at the solution [m]
    initial_residuals_m: np.ndarray  # (N,) per-sample residual norm of the initial model [m]
    mean_residual_m: float           # over inliers [m]
    rms_residual_m: float            # over inliers [m]
    max_residual_m: float            # over inliers [m]
    sigma_m: float                   # estimated per-axis marker noise [m]
    outliers: list[int]              # indices of samples the robust loss down-weighted
    weights: np.ndarray              # (N,) final robust weights in [0, 1]
    holdout_rms_m: float | None      # k-fold hold-out RMS residual over inliers [m]
    holdout_mean_m: float | None
    condition_number: float          # of the column-normalised Jacobian
    singular_values: np.ndarray      # (15,) of the column-normalised Jacobian
    warnings: list[str]
    solver: str
    solve_time_s: float              # the solve itself (no hold-out, no statistics)
    iterations: int                  # number of program solves (scale schedule)
    robust: str | None

    @property
    def params(self) -> ModelParameters:
        return ModelParameters.from_vector(self.x)

    def estimates(self) -> list[ParameterEstimate]:
        return [ParameterEstimate(n, float(v), float(s), u)
                for n, v, s, u in zip(PARAMETER_NAMES, self.x, self.std, PARAMETER_UNITS)]

    def table(self) -> str:
        """A human-readable parameter table (mm, deg for readability)."""
        lines = [f"{'parameter':<14} {'estimate':>12} {'std':>10}  unit"]
        for e in self.estimates():
            k, u = (1e3, "mm") if e.unit == "m" else (np.degrees(1), "deg") if e.unit == "rad" \
                else (1.0, "-")
            lines.append(f"{e.name:<14} {e.value * k:>12.4f} {e.std * k:>10.4f}  {u}")
        return "\n".join(lines)


# --- the loss -------------------------------------------------------------
def _rho(s: np.ndarray, loss: str | None) -> tuple[np.ndarray, np.ndarray]:
    """rho(s) and rho'(s) for s = |r|^2 / c^2 (scipy's conventions)."""
    if loss is None:
        return s, np.ones_like(s)
    if loss == "huber":
        inside = s <= 1.0
        root = np.sqrt(np.maximum(s, 1e-300))
        return np.where(inside, s, 2.0 * root - 1.0), np.where(inside, 1.0, 1.0 / root)
    return np.log1p(s), 1.0 / (1.0 + s)  # cauchy


class _DataCost:
    """0.5 sum_i c^2/sigma^2 rho(|r_i|^2 / c^2): value and analytic gradient, vectorised."""

    def __init__(self, q, marker_C, noise_m, loss, scale_m):
        self.q, self.m = q, marker_C
        self.inv_n2 = 1.0 / noise_m**2
        self.loss, self.c2 = loss, (scale_m**2 if loss else 1.0)
        self.evaluations = 0

    def value_and_gradient(self, x):
        self.evaluations += 1
        r, J = residuals_and_jacobian(x, self.q, self.m)
        s = np.einsum("ni,ni->n", r, r) / self.c2
        rho, drho = _rho(s, self.loss)
        value = 0.5 * self.c2 * self.inv_n2 * rho.sum()
        grad = self.inv_n2 * np.einsum("n,ni,nik->k", drho, r, J)
        return value, grad

    def __call__(self, x):
        if x.dtype == object:
            xv = ExtractValue(x).ravel()
            dx = ExtractGradient(x)
            value, grad = self.value_and_gradient(xv)
            return AutoDiffXd(value, grad @ dx)
        return self.value_and_gradient(np.asarray(x, float))[0]


def _make_solver(name: str):
    return {"snopt": SnoptSolver, "ipopt": IpoptSolver, "nlopt": NloptSolver}[name]()


def _solver_options(name: str) -> SolverOptions:
    opts = SolverOptions()
    sid = _make_solver(name).solver_id()
    if name == "snopt":
        opts.SetOption(sid, "Major optimality tolerance", 1e-9)
        opts.SetOption(sid, "Major feasibility tolerance", 1e-9)
        opts.SetOption(sid, "Major iterations limit", 2000)
    elif name == "ipopt":
        opts.SetOption(sid, "tol", 1e-10)
        opts.SetOption(sid, "print_level", 0)
    elif name == "nlopt":
        opts.SetOption(sid, "xtol_rel", 1e-10)
        opts.SetOption(sid, "max_eval", 5000)
        opts.SetOption(sid, "algorithm", "LD_SLSQP")
    return opts


def _bounds(x_prior, options: SolveOptions) -> tuple[np.ndarray, np.ndarray]:
    lo = np.full(NUM_PARAMETERS, -np.inf)
    hi = np.full(NUM_PARAMETERS, np.inf)
    lo[ROT], hi[ROT] = -np.pi, np.pi
    lo[TRANS], hi[TRANS] = -options.translation_bound_m, options.translation_bound_m
    lo[SCALE], hi[SCALE] = options.scale_bounds
    lo[LENGTHS] = x_prior[LENGTHS] - options.length_bound_m
    hi[LENGTHS] = x_prior[LENGTHS] + options.length_bound_m
    lo[OFFSETS] = x_prior[OFFSETS] - options.offset_bound_rad
    hi[OFFSETS] = x_prior[OFFSETS] + options.offset_bound_rad
    return lo, hi


def _prior_weights(options: SolveOptions) -> np.ndarray:
    w = np.zeros(NUM_PARAMETERS)
    w[LENGTHS] = 1.0 / options.length_prior_sigma_m**2
    w[OFFSETS] = 1.0 / options.offset_prior_sigma_rad**2
    return w


def _solve_program(q, marker_C, x0, x_prior, options: SolveOptions, loss, scale_m):
    """One MathematicalProgram solve from x0; returns (solution, cost evaluations).

    The decision variables are the 15 parameters in whitened coordinates,
    x = x0 + A z with A = L^-T and L L^T the Gauss-Newton Hessian at x0: the
    quasi-Newton solver then sees a near-identity Hessian and needs a handful
    of iterations instead of a hundred. Bounds on x become linear
    constraints on z; priors are quadratic costs on z.
    """
    lo, hi = _bounds(x_prior, options)
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
    cost = _DataCost(q, marker_C, options.noise_m, loss, scale_m)
    r, J = residuals_and_jacobian(x0, q, marker_C)
    if loss:
        _, wr = _rho(np.einsum("ni,ni->n", r, r) / cost.c2, loss)
        J = J * np.sqrt(wr)[:, None, None]
    J = J.reshape(-1, NUM_PARAMETERS)
    w_prior = _prior_weights(options)
    H = J.T @ J * cost.inv_n2 + np.diag(w_prior) + 1e-9 * np.eye(NUM_PARAMETERS)
    try:
        L = np.linalg.cholesky(H)
        A = np.linalg.inv(L.T)
    except np.linalg.LinAlgError:
        A = np.diag(1.0 / np.sqrt(np.diag(H)))

    prog = MathematicalProgram()
    z = prog.NewContinuousVariables(NUM_PARAMETERS, "z")
    finite = np.isfinite(lo) | np.isfinite(hi)
    prog.AddLinearConstraint(A[finite], (lo - x0)[finite], (hi - x0)[finite], z
                             ).evaluator().set_description(
        "parameter bounds (ruler +- length_bound_m, offsets +- offset_bound_rad, scales, |t|)")
    # Weak priors 0.5 sum w (x - x_prior)^2 with x = x0 + A z.
    Wd = np.diag(w_prior)
    prog.AddQuadraticCost(A.T @ Wd @ A, A.T @ Wd @ (x0 - x_prior), z
                          ).evaluator().set_description("ruler prior")

    def data_cost(zv):
        if zv.dtype == object:
            zval = ExtractValue(zv).ravel()
            dz = ExtractGradient(zv)
            value, grad = cost.value_and_gradient(x0 + A @ zval)
            return AutoDiffXd(value, (grad @ A) @ dz)
        return cost.value_and_gradient(x0 + A @ np.asarray(zv, float))[0]

    prog.AddCost(data_cost, vars=z, description="marker residuals")
    z0 = np.zeros(NUM_PARAMETERS)
    solver = _make_solver(options.solver)
    result = solver.Solve(prog, z0, _solver_options(options.solver))
    sol = x0 + A @ result.GetSolution(z)
    if not result.is_success():
        status = result.get_solution_result()
        if not np.all(np.isfinite(sol)):
            raise CalibrationError(
                f"the {options.solver} solve failed ({status}); infeasible constraints: "
                f"{result.GetInfeasibleConstraintNames(prog)}. Check the samples and the "
                f"initial robot model")
        # SNOPT may stop with "cannot improve" at an optimum flat to rounding;
        # the residual statistics judge the point.
        log.debug("%s returned %s; using its last point", options.solver, status)
    return sol, cost.evaluations


def initial_guess(q, marker_C, robot: RobotParams, *, rigid_init: bool = True,
                  SR: np.ndarray | None = None, t_m: np.ndarray | None = None) -> np.ndarray:
    """x0 from a robot model; R, t from a Kabsch fit of its tips to the markers."""
    p = ModelParameters.from_robot(robot, SR=SR, t_m=t_m)
    if rigid_init:
        tips = predict(ModelParameters(np.zeros(3), np.zeros(3), 1.0, 1.0, p.lengths3_m,
                                       p.offsets4_rad).to_vector(), q)
        R, t = kabsch(tips, marker_C)
        p.rotation_vector = vector_from_rotation(R)
        p.translation_m = t
        p.scale_y = p.scale_z = 1.0
    return p.to_vector()


def observability(x, q, marker_C) -> tuple[float, np.ndarray, list[str]]:
    """Condition number and singular values of the column-normalised Jacobian,
    and the parameters in the weakest direction."""
    _, J = residuals_and_jacobian(x, q, marker_C)
    J = J.reshape(-1, NUM_PARAMETERS)
    norms = np.linalg.norm(J, axis=0)
    if np.any(norms < 1e-12):
        dead = [PARAMETER_NAMES[i] for i in np.flatnonzero(norms < 1e-12)]
        return np.inf, np.zeros(NUM_PARAMETERS), dead
    _, sv, Vt = np.linalg.svd(J / norms, full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf
    weakest = Vt[-1]
    names = [PARAMETER_NAMES[i] for i in np.argsort(-np.abs(weakest))
             if abs(weakest[i]) > 0.3]
    return cond, sv, names


def _check_inputs(q, marker_C):
    n = len(q)
    if n < MIN_SAMPLES:
        raise CalibrationError(
            f"{n} samples cannot determine the 15 parameters; at least {MIN_SAMPLES} "
            f"(about 50 recommended) are needed: collect more poses")
    bad = np.flatnonzero(~(np.isfinite(q).all(axis=1) & np.isfinite(marker_C).all(axis=1)))
    if bad.size:
        raise CalibrationError(
            f"samples {bad.tolist()} contain NaN or infinite joint angles or marker "
            f"positions; drop or re-record them")


def _robust_sigma(norm2: np.ndarray) -> float:
    """Per-axis noise from the median squared residual norm (robust to outliers)."""
    return float(np.sqrt(np.median(norm2) / _CHI2_3_MEDIAN))


def _fit(q, m, x0, x_prior, options: SolveOptions):
    """The solve schedule; returns x, weights, outliers, scale, solves."""
    x, _ = _solve_program(q, m, x0, x_prior, options, None, 1.0)
    solves = 1
    n = len(q)
    inlier = np.ones(n, bool)
    scale = None
    if options.robust:
        r = predict(x, q) - m
        norm2 = np.einsum("ni,ni->n", r, r)
        # First at a wide scale from the least-squares residuals, then at ~3 sigma.
        scale = options.robust_scale_m or 3.0 * max(_robust_sigma(norm2), options.noise_m / 4)
        wide = max(scale, float(np.sqrt(np.median(norm2))) * 2.0)
        for c in ([wide, scale] if options.robust_scale_m is None else [scale]):
            x, _ = _solve_program(q, m, x, x_prior, options, options.robust, c)
            solves += 1
        if options.robust_scale_m is None:
            r = predict(x, q) - m
            norm2 = np.einsum("ni,ni->n", r, r)
            new_scale = 3.0 * max(_robust_sigma(norm2), options.noise_m / 4)
            if abs(new_scale - scale) > 0.2 * scale:
                scale = new_scale
                x, _ = _solve_program(q, m, x, x_prior, options, options.robust, scale)
                solves += 1
    r = predict(x, q) - m
    norm2 = np.einsum("ni,ni->n", r, r)
    sigma = _robust_sigma(norm2[inlier]) if options.robust else None
    if options.robust:
        inlier = norm2 <= _CHI2_3_GATE * sigma**2
        _, weights = _rho(norm2 / scale**2, options.robust)
    else:
        weights = np.ones(n)
    return x, weights, inlier, scale, solves


def solve_calibration(samples: list[CalibrationSample] | None = None, *,
                      q: np.ndarray | None = None, marker_C: np.ndarray | None = None,
                      robot: RobotParams | None = None, options: SolveOptions | None = None,
                      x0: np.ndarray | None = None) -> CalibrationResult:
    """Calibrate the camera-to-arm map and the arm's lengths and offsets.

    Args:
        samples: recorded samples (their measured joint angles are used), or
            pass ``q`` (N, 5) and ``marker_C`` (N, 3) directly.
        robot: the model to start from and to centre the priors on (the ruler
            model, ``nominal()``, by default).
        options: SolveOptions (robust loss, priors, solver, hold-out).
        x0: an explicit start (15,); R and t are still rigid-fitted unless
            ``options.rigid_init`` is False.

    Raises:
        CalibrationError: too few samples, NaN samples, poses that leave a
            parameter unobservable (unless options.require_observable is
            False, then a warning), or a failed solve.
    """
    options = (options or SolveOptions()).validate()
    robot = robot or nominal()
    if samples is not None:
        q, marker_C = samples_to_arrays(samples)
    q = np.atleast_2d(np.asarray(q, float))
    marker_C = np.atleast_2d(np.asarray(marker_C, float))
    _check_inputs(q, marker_C)
    warnings: list[str] = []
    if len(q) < RECOMMENDED_SAMPLES:
        warnings.append(f"only {len(q)} samples; {RECOMMENDED_SAMPLES}+ (about 50) give a "
                        f"trustworthy calibration and hold-out estimate")
    x_prior = ModelParameters.from_robot(robot).to_vector()
    if x0 is None:
        x_start = initial_guess(q, marker_C, robot, rigid_init=options.rigid_init)
    else:
        x_start = np.asarray(x0, float).copy()
        if options.rigid_init:
            p = ModelParameters.from_vector(x_start)
            tips = predict(ModelParameters(np.zeros(3), np.zeros(3), 1.0, 1.0, p.lengths3_m,
                                           p.offsets4_rad).to_vector(), q)
            R, t = kabsch(tips, marker_C)
            x_start[ROT], x_start[TRANS] = vector_from_rotation(R), t
    cond0, _, weak0 = observability(x_start, q, marker_C)
    if not cond0 < options.max_condition:
        msg = (f"the {len(q)} poses leave parameters unobservable (condition number "
               f"{cond0:.3g} > {options.max_condition:g}); weakest: {weak0}. Add poses that "
               f"move every joint across its range (see calibration.poses.generate_poses)")
        if options.require_observable:
            raise CalibrationError(msg)
        warnings.append(msg)

    t0 = time.perf_counter()
    x, weights, inlier, scale, solves = _fit(q, marker_C, x_start, x_prior, options)
    solve_time = time.perf_counter() - t0

    r, J = residuals_and_jacobian(x, q, marker_C)
    norms = np.linalg.norm(r, axis=1)
    n_in = int(inlier.sum())
    dof = max(3 * n_in - NUM_PARAMETERS, 1)
    sigma = float(np.sqrt(np.sum(norms[inlier] ** 2) / dof))
    Jw = (J[inlier]).reshape(-1, NUM_PARAMETERS)
    cov = sigma**2 * np.linalg.pinv(Jw.T @ Jw)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    cond, sv, weak = observability(x, q[inlier], marker_C[inlier])
    if not cond < options.max_condition and cond0 < options.max_condition:
        warnings.append(f"at the solution the condition number is {cond:.3g}; weakest "
                        f"parameters: {weak}")
    outliers = np.flatnonzero(~inlier).tolist()
    if not options.robust:
        gate = np.sqrt(_CHI2_3_GATE) * _robust_sigma(norms**2)
        suspects = np.flatnonzero(norms > gate).tolist()
        if suspects:
            warnings.append(f"samples {suspects} have residuals beyond the 99.99 % gate "
                            f"({gate * 1e3:.1f} mm); consider --robust cauchy")
    if outliers:
        log.info("robust %s loss down-weighted samples %s", options.robust, outliers)
    initial_norms = np.linalg.norm(predict(x_start, q) - marker_C, axis=1)

    holdout_rms = holdout_mean = None
    if options.holdout_folds and options.holdout_folds >= 2 and n_in >= 2 * MIN_SAMPLES:
        errs = []
        idx = np.flatnonzero(inlier)
        k = options.holdout_folds
        for f in range(k):
            test = idx[f::k]
            train = np.setdiff1d(np.arange(len(q)), test)
            xf, *_ = _fit(q[train], marker_C[train], x, x_prior, options)
            errs.append(np.linalg.norm(predict(xf, q[test]) - marker_C[test], axis=1))
        errs = np.concatenate(errs)
        holdout_rms, holdout_mean = float(np.sqrt(np.mean(errs**2))), float(errs.mean())
    for w in warnings:
        log.warning(w)
    return CalibrationResult(
        x=x, x_initial=x_start, std=std, covariance=cov, correlation=corr,
        residuals_m=norms, initial_residuals_m=initial_norms,
        mean_residual_m=float(norms[inlier].mean()),
        rms_residual_m=float(np.sqrt(np.mean(norms[inlier] ** 2))),
        max_residual_m=float(norms[inlier].max()), sigma_m=sigma,
        outliers=outliers, weights=np.asarray(weights, float), holdout_rms_m=holdout_rms,
        holdout_mean_m=holdout_mean, condition_number=cond, singular_values=sv,
        warnings=warnings, solver=options.solver, solve_time_s=solve_time, iterations=solves,
        robust=options.robust)
