"""What makes a plan cheaper gives the same answers: the reused IK program, the
symbolic wrist term, the end check of a follow-through, the compiled budget search
of the path check, the compiled tip Jacobian and spline evaluation, the planner's
HermiteSpline paths, the end check on the path check's pairs."""

import gc
import weakref

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import MathematicalProgram

from shunjun_drake import scene
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.collision import (
    PathCollisionError,
    check_collisions,
    check_posture,
    pairs_within,
)
from shunjun_drake.planning.ik import _verify
from shunjun_drake.planning.ik_problem import IkOptions, WristCost, ik_program, solve_once
from shunjun_drake.planning.kernels import far_limits, first_exceeding
from shunjun_drake.planning.model import PlanningModel, follow_through_context
from shunjun_drake.planning.planner import _timed_swing, plan_strike
from shunjun_drake.planning.spline import HermiteSpline
from shunjun_drake.planning.strike import PlannerOptions, StrikeRequest
from shunjun_drake.planning.techniques import technique_spec
from shunjun_drake.planning.timing import ToppraParametrizer
from shunjun_drake.planning.waypoints import load_waypoints
from shunjun_drake.robot import seed_measured
from shunjun_drake.rules import TECHNIQUE_TARGET

SIDES = {"men": "front", "kote": "left", "do": "right", "tsuki": "front"}


@pytest.fixture(scope="module")
def model():
    return PlanningModel(seed_measured(), opponent=scene.OpponentPlacement())


@pytest.fixture(scope="module")
def waypoints():
    return load_waypoints(robot=seed_measured())


@pytest.mark.parametrize("technique", ["men", "kote", "do", "tsuki"])
def test_reused_ik_program_gives_a_fresh_programs_solution(model, waypoints, technique):
    """The model's IK program, posed and solved for another target, start and pairs
    first, then for this one, finds exactly what a program built for this solve alone
    finds, in every clearance mode; and the posture is a valid strike."""
    side = SIDES[technique]
    spec = technique_spec(technique, side)
    options = IkOptions()
    C = model.target_centre_O_to_A(TECHNIQUE_TARGET[technique])
    q0 = model.to_true(waypoints.seed(technique, side))
    pairs = sorted({ids for _, _, ids in model.close_pairs(q0, spec.target, 0.05)},
                   key=lambda p: (p[0].get_value(), p[1].get_value()))[:3]
    assert pairs
    solutions = []
    for kw in (dict(collision=False), dict(collision=True), dict(collision=True, pairs=pairs)):
        # Another target, start and pair list first: what the reuse must replace.
        solve_once(model, spec, C + [0.02, -0.01, 0.015], q0 + 0.05, options,
                   **{**kw, "pairs": pairs[:1] if "pairs" in kw else None})
        _, reused, q_reused = solve_once(model, spec, C, q0, options, **kw)
        _, fresh, q_fresh = solve_once(model, spec, C, q0, options, fresh=True, **kw)
        assert reused.is_success() == fresh.is_success()
        np.testing.assert_array_equal(q_reused, q_fresh)
        assert reused.get_optimal_cost() == fresh.get_optimal_cost()
        solutions.append(q_reused)
    # The clearance over every pair: a valid strike posture.
    ok, figures, why = _verify(model, spec, C, solutions[1], options)
    assert ok, why
    assert figures["contact_error_m"] < 2e-3
    # One program per mode and model: kept, a new scene (model) gets its own, and the
    # programs go with their model.
    assert ik_program(model, spec, options) is ik_program(model, spec, options)
    other = PlanningModel(seed_measured(), opponent=scene.OpponentPlacement(distance_m=0.5))
    assert ik_program(other, spec, options) is not ik_program(model, spec, options)
    gone = weakref.ref(other)
    del other
    gc.collect()
    assert gone() is None


def test_symbolic_wrist_term_is_the_fk_wrists_term(model, rng):
    """The wrist term Drake evaluates is w (|wrist - C| - l)^2 with the package FK's
    wrist, and its gradient that term's central difference."""
    robot = model.robot
    C, ell, w = np.array([0.35, -0.12, 0.18]), 0.31, 100.0
    term = WristCost(model, np.zeros(3), ell, w)
    term.set_target(C)
    prog = MathematicalProgram()
    q = prog.NewContinuousVariables(5, "q")
    binding = prog.AddCost(term.expression(q))

    def fk_term(x):
        wrist = forward_kinematics(x, robot.lengths3_m)[0][4]
        return w * (np.linalg.norm(wrist - C) - ell) ** 2

    for _ in range(20):
        x = rng.uniform(model.lower_true, model.upper_true)
        ad = prog.EvalBinding(binding, InitializeAutoDiff(x))
        assert ExtractValue(ad).item() == pytest.approx(fk_term(x), rel=1e-12, abs=1e-12)
        h = 1e-6
        fd = [(fk_term(x + h * e) - fk_term(x - h * e)) / (2 * h) for e in np.eye(5)]
        np.testing.assert_allclose(ExtractGradient(ad).ravel(), fd, atol=1e-5)


def test_compiled_budget_search_matches_numpy(rng):
    """first_exceeding and far_limits answer what the numpy expressions they replace do."""
    n, num = 300, 30
    arc = np.concatenate([np.zeros((1, num)), np.cumsum(rng.uniform(0, 1e-3, (n - 1, num)),
                                                         axis=0)])
    slack = rng.uniform(0, 1e-3, num)
    for _ in range(200):
        i = int(rng.integers(0, n - 1))
        limits = rng.uniform(0, 0.05, num)
        limits[rng.random(num) < 0.5] = np.inf
        over = (arc[i + 1:] > arc[i] + (limits - slack)).any(axis=1)
        expect = i + 1 + int(over.argmax()) if over.any() else n
        assert first_exceeding(arc, slack, i, limits) == expect
    assert first_exceeding(arc, slack, 0, np.full(num, np.inf)) == n
    lb = rng.uniform(-0.01, 0.1, 400)
    cols = rng.integers(0, num, 400)
    limits, near = far_limits(lb, cols, 0.05, num)
    expect = np.full(num, np.inf)
    np.minimum.at(expect, cols[lb >= 0.05], lb[lb >= 0.05])
    np.testing.assert_array_equal(limits, expect)
    np.testing.assert_array_equal(near, np.flatnonzero(lb < 0.05))


def test_end_check_catches_a_collision_the_path_check_catches(model):
    """The strike posture lies in the men: with the men an obstacle (context None) both
    the path check of the swing there and the one query at its end refuse it; with
    the men the target, both pass."""
    plan = plan_strike(StrikeRequest("men", list(model.target_centre_O_to_A("men")),
                                     request_id=1), model=model)
    traj = HermiteSpline.from_trajectory(plan.trajectory)
    k = int(np.searchsorted(traj.t, plan.strike_time_s))
    true = HermiteSpline(traj.t[:k + 1], traj.q[:k + 1], traj.qd[:k + 1]).offset(
        model.robot.offsets)
    end = true.value(true.end_time()).ravel()
    with pytest.raises(PathCollisionError, match="refused"):
        check_collisions(model, true, None, clearance_m=0.001)
    with pytest.raises(PathCollisionError, match="shinai_valid .* from opponent::men"):
        check_posture(model, end, None, clearance_m=0.001)
    check_collisions(model, true, "men", clearance_m=0.001)
    check_posture(model, end, "men", clearance_m=0.001)


@pytest.mark.parametrize("placement", [scene.OpponentPlacement(distance_m=d, lateral_m=y)
                                       for d, y in ((0.48, -0.02), (0.48, 0.02), (0.5, 0.0))],
                         ids=lambda p: f"d{p.distance_m:.2f}y{p.lateral_m:+.2f}")
def test_a_follow_through_refused_at_its_end_is_refused_by_the_path_check(placement):
    """A kote's follow-through the planner refuses before timing it (its end within the
    clearance of the stand) is one the path check of the timed follow-through refuses
    too: the end check only saves the timing. Its plan keeps the same clearance."""
    model = PlanningModel(seed_measured(), opponent=placement)
    options = PlannerOptions()
    plan = plan_strike(StrikeRequest("kote", list(model.target_centre_O_to_A("kote")),
                                     "left", 1), model=model, options=options)
    postures = np.asarray(plan.figures["postures_servo"])
    context = follow_through_context("kote")
    refused = 0
    for geometry in options.geometries:
        for scale in (1.0, 0.5):
            try:
                _timed_swing(model, postures, plan.posture, geometry, ToppraParametrizer(),
                             options, scale, check_path=True)
            except PathCollisionError:
                refused += 1
                (approach, _), k_strike, _ = _timed_swing(
                    model, postures, plan.posture, geometry, ToppraParametrizer(), options,
                    scale, check_path=False)
                past = HermiteSpline(approach.t[k_strike:], approach.q[k_strike:],
                                     approach.qd[k_strike:]).offset(model.robot.offsets)
                with pytest.raises(PathCollisionError, match="refused"):
                    check_collisions(model, past, context,
                                     clearance_m=options.path_clearance_m)
    assert refused       # the full follow-through ends by the stand at these placements
    assert plan.figures["path_clearance_m"] >= options.path_clearance_m


def test_staged_toppra_is_toppras_toppra(waypoints):
    """StagedTOPPRA gives toppra's TOPPRA's answers bit for bit on a swing's path: the
    controllable sets, the parametrisation from rest to rest and to a set speed, and the
    NaNs (and None) where the end speed asked for is not controllable."""
    import toppra.algorithm as algo

    from shunjun_drake.planning.path import swing_path
    from shunjun_drake.planning.timing import (
        SOLVER,
        _DrakeGeometricPath,
        _gridpoints,
        _toppra_constraints,
    )
    from shunjun_drake.planning.toppra_steps import StagedTOPPRA

    r = seed_measured()
    home, windup = waypoints.home_posture, waypoints.posture("windup_front")
    strike = waypoints.seed("men", "front")
    path = swing_path(np.array([home, windup, strike]), r.velocity_limit,
                      r.acceleration_limit, geometry="overlap")
    cons = _toppra_constraints(tuple(r.velocity_limit.tolist()),
                               tuple(r.acceleration_limit.tolist()))
    grid = _gridpoints(path, 48)
    theirs, ours = (cls(cons, _DrakeGeometricPath(path), gridpoints=grid, solver_wrapper=SOLVER)
                    for cls in (algo.TOPPRA, StagedTOPPRA))
    K = theirs.compute_controllable_sets(0.0, 0.0)
    np.testing.assert_array_equal(ours.compute_controllable_sets(0.0, 0.0), K)
    assert np.all(np.isfinite(K)) and K[len(K) // 2, 1] > 0.1
    for sd_end in (0.0, 0.5 * float(np.sqrt(K[-2, 1]))):
        a, b = (x.compute_parameterization(0.0, sd_end) for x in (theirs, ours))
        for u, w in zip(a, b):
            np.testing.assert_array_equal(u, w)
        assert np.all(np.isfinite(b[1])) and b[1][-1] == pytest.approx(sd_end, abs=1e-6)
    # An end speed that the path cannot reach from rest: both say so alike.
    fast = 50.0 * float(np.sqrt(K[:, 1].max()))
    np.testing.assert_array_equal(ours.compute_controllable_sets(fast, fast),
                                  theirs.compute_controllable_sets(fast, fast))
    assert np.isnan(ours.compute_controllable_sets(fast, fast)).any()
    a, b = (x.compute_parameterization(0.0, fast) for x in (theirs, ours))
    assert a[1] is None and b[1] is None


def _numpy_tip_jacobian(q, lengths, offsets):
    """kinematics.tip_jacobian's numpy expression (before its compiled loop)."""
    from shunjun_drake.kinematics import joint_axes_in_A
    p, R = forward_kinematics(q, lengths, offsets)
    return np.swapaxes(np.cross(joint_axes_in_A(R), p[..., 5:6, :] - p[..., :5, :]), -1, -2)


def test_compiled_tip_jacobian_is_numpys(rng):
    """The compiled tip Jacobian gives numpy's cross products bit for bit, in every batch
    shape, and is the derivative of the tip (central differences)."""
    from shunjun_drake.kinematics import tip_jacobian, tip_position
    r = seed_measured()
    q = rng.uniform(-2.5, 2.5, size=(60, 5))
    for qq in (q, q[0], q.reshape(6, 10, 5)):
        J = tip_jacobian(qq, r.lengths3_m, r.offsets)
        np.testing.assert_array_equal(J, _numpy_tip_jacobian(qq, r.lengths3_m, r.offsets))
    h = 1e-6
    fd = np.stack([(tip_position(q + h * e, r.lengths3_m, r.offsets)
                    - tip_position(q - h * e, r.lengths3_m, r.offsets)) / (2 * h)
                   for e in np.eye(5)], axis=-1)
    np.testing.assert_allclose(tip_jacobian(q, r.lengths3_m, r.offsets), fd, atol=1e-8)


def _numpy_eval_all(spline, ts, orders=(0, 1, 2)):
    """HermiteSpline.eval_all's numpy expressions (before its compiled loop)."""
    ts = np.clip(np.atleast_1d(np.asarray(ts, float)), spline.t[0], spline.t[-1])
    i = np.clip(np.searchsorted(spline.t, ts, side="right") - 1, 0, len(spline.t) - 2)
    tau = (ts - spline.t[i])[:, None]
    c0, c1, c2, c3 = (c[i] for c in spline._c)
    table = {0: c0 + tau * (c1 + tau * (c2 + tau * c3)), 1: c1 + tau * (2 * c2 + 3 * tau * c3),
             2: 2 * c2 + 6 * tau * c3}
    return [table[k] for k in orders]


def test_compiled_spline_evaluation_is_numpys(rng):
    """The compiled HermiteSpline evaluation gives the numpy expressions' values bit for
    bit: inside pieces, on breaks (the piece after), before and after the ends (clipped),
    from transposed (non-contiguous) knot arrays, and agrees with Drake's CubicHermite."""
    t = np.cumsum(rng.uniform(1e-3, 2e-2, 80))
    spline = HermiteSpline(t, rng.normal(size=(80, 5)), rng.normal(size=(5, 80)).T)
    ts = np.concatenate([rng.uniform(t[0] - 0.05, t[-1] + 0.05, 500), t])
    for a, b in zip(spline.eval_all(ts), _numpy_eval_all(spline, ts)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(spline.eval(ts[:7], 1), _numpy_eval_all(spline, ts[:7], (1,))[0])
    drake = spline.to_piecewise_polynomial()
    inside = ts[(ts > t[0]) & (ts < t[-1])]
    np.testing.assert_allclose(spline.vector_values(inside), drake.vector_values(inside),
                               atol=1e-12)
    np.testing.assert_allclose(spline.derivative(2).vector_values(inside[:50]),
                               drake.derivative(2).vector_values(inside[:50]), atol=1e-8)


def test_spline_paths_are_the_piecewise_polynomials(waypoints):
    """swing_spline is swing_trajectory's curve (its knots and in between), the overlap
    path (a HermiteSpline) is the superposed segments' Drake curves, and both
    parametrisers time it (Drake's Toppra from its PiecewisePolynomial)."""
    from shunjun_drake.planning.path import overlapped_swing, swing_spline, swing_trajectory
    from shunjun_drake.planning.timing import DrakeToppraParametrizer
    r = seed_measured()
    v, a = r.velocity_limit, r.acceleration_limit
    P = np.array([waypoints.home_posture, waypoints.posture("windup_front"),
                  waypoints.seed("men", "front")])
    drake, ours = swing_trajectory(P, v, a), swing_spline(P, v, a)
    np.testing.assert_allclose(ours.t, drake.get_segment_times(), atol=0)
    s = np.linspace(0.0, drake.end_time(), 997)
    for k in (0, 1, 2):
        np.testing.assert_allclose(ours.derivative(k).vector_values(s) if k else
                                   ours.vector_values(s),
                                   drake.derivative(k).vector_values(s) if k else
                                   drake.vector_values(s), atol=1e-9)
    path, s_last = overlapped_swing(P, v, a, last_overlap_s=0.0)
    assert isinstance(path, HermiteSpline) and 0.0 < s_last < path.end_time()
    segs = [swing_trajectory(P[k:k + 2], v, a, straight_last=k == 1) for k in (0, 1)]
    start2 = segs[0].end_time()         # last_overlap_s = 0: no overlap onto the target
    tau = np.clip(s - start2, 0.0, segs[1].end_time())
    expect = (segs[0].vector_values(np.clip(s, 0.0, segs[0].end_time())).T
              + segs[1].vector_values(tau).T - P[1])
    s = s[s <= path.end_time()]
    np.testing.assert_allclose(path.vector_values(s).T, expect[:len(s)], atol=1e-9)
    timed = ToppraParametrizer().parametrize(path, v, a)
    by_drake = DrakeToppraParametrizer(PlanningModel(r).plant).parametrize(path, v, a)
    assert by_drake.end_time() == pytest.approx(timed.end_time(), rel=0.05)


def test_end_check_is_the_close_pairs_verdict(model, rng):
    """check_posture (the path check's pairs, bounded first) refuses exactly the postures
    where some arm pair of the context is within the clearance (every pair SceneGraph
    finds), over random postures and in the men's and no target's context."""
    q = rng.uniform(model.lower_true, model.upper_true, size=(150, 5))
    refused = 0
    for target in ("men", None):
        for clearance in (0.001, 0.01):
            for qk in q:
                truth = bool(model.close_pairs(qk, target, clearance))
                try:
                    check_posture(model, qk, target, clearance_m=clearance)
                    said = False
                except PathCollisionError:
                    said = True
                assert said == truth, (qk, target, clearance)
                refused += said
    assert 0 < refused < 4 * len(q)


def test_pairs_within_are_the_close_pairs(model, rng):
    """pairs_within (the path check's broad phase, then a query per pair) lists the very
    pairs, ids and distances close_pairs (every pair SceneGraph finds) lists within a
    distance below the never-near bound, over random postures in two contexts."""
    q = rng.uniform(model.lower_true, model.upper_true, size=(150, 5))
    listed = 0
    for target in ("kote", None):
        for qk in q:
            truth = sorted((ids[0].get_value(), ids[1].get_value(), d)
                           for d, _, ids in model.close_pairs(qk, target, 0.009))
            said = sorted((ids[0].get_value(), ids[1].get_value(), d)
                          for d, ids in pairs_within(model, qk, target, 0.009))
            assert [k[:2] for k in said] == [k[:2] for k in truth], (qk, target)
            np.testing.assert_allclose([k[2] for k in said], [k[2] for k in truth], atol=1e-12)
            listed += len(truth)
    assert listed > 0


def test_plan_servo_angles_at_are_its_trajectorys(model, waypoints):
    """StrikePlan.servo_angles_at (the planner's spline) gives the servo angles its
    trajectory (the PiecewisePolynomial) gives, over the whole plan."""
    C = model.target_centre_O_to_A("kote")
    plan = plan_strike(StrikeRequest("kote", list(C), "", 1), model=model, waypoints=waypoints)
    t = np.linspace(0.0, plan.duration_s, 301)
    np.testing.assert_allclose(plan.servo_angles_at(t), plan.trajectory.vector_values(t).T,
                               atol=1e-12)
    assert np.ptp(plan.servo_angles_at(t), axis=0).max() > 0.3
