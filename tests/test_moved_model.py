"""PlanningModel.moved is a context change (the opponent's frame is a context parameter),
not a new plant: what it says about collisions is what a model built from scratch with
the opponent standing there says."""

import dataclasses

import numpy as np
import pytest
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake import scene
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.broad_phase import path_pairs
from shunjun_drake.planning.collision import PathCollisionError, check_collisions
from shunjun_drake.planning.model import (
    FOLLOW_THROUGH_MEETS,
    PlanningModel,
    follow_through_context,
)
from shunjun_drake.planning.planner import try_plan_strike
from shunjun_drake.planning.strike import StrikePlan, StrikeRequest
from shunjun_drake.robot import NUM_JOINTS, RobotParams

SHIFTS = [(0.03, -0.02, 0.01), (-0.04, 0.05, -0.02)]
KEYS = [None, "men", "kote", "do", follow_through_context("men"),
        follow_through_context("kote", "target"), ("do", "seen"), (None, "seen")]


@pytest.fixture(scope="module")
def base():
    return PlanningModel(RobotParams(), opponent=scene.OpponentPlacement())


def _fresh(base, shift_A):
    d_W = base.X_WA.rotation().matrix() @ np.asarray(shift_A, float)
    o = base.opponent
    return PlanningModel(base.robot, opponent=dataclasses.replace(
        o, distance_m=o.distance_m + d_W[0], lateral_m=o.lateral_m + d_W[1],
        height_m=o.height_m + d_W[2]))


def _near_postures(model, count=12, seed=1):
    """Random postures within the joint limits with the arm within 5 cm of the opponent."""
    rng = np.random.default_rng(seed)
    out = []
    for q in rng.uniform(model.lower_true, model.upper_true, size=(3000, NUM_JOINTS)):
        if any(any(n.startswith("opponent::") for n in model.pair_names(ids))
               for _, _, ids in model.close_pairs(q, None, 0.05)):
            out.append(q)
            if len(out) == count:
                break
    assert len(out) == count
    return out


def _distances(model, q, key):
    return sorted((model.pair_names(ids), d) for d, _, ids in model.close_pairs(q, key, 0.1))


@pytest.mark.parametrize("shift", SHIFTS)
def test_a_moved_model_measures_what_a_fresh_one_does(base, shift):
    moved, fresh = base.moved(shift), _fresh(base, shift)
    assert moved.plant is base.plant                       # shared, not rebuilt
    np.testing.assert_allclose(moved.target_centre_O_to_A("men"),
                               fresh.target_centre_O_to_A("men"), atol=1e-12)
    postures = _near_postures(fresh)
    touching = 0
    for key in KEYS:
        for q in postures:
            a, b = _distances(moved, q, key), _distances(fresh, q, key)
            assert [n for n, _ in a] == [n for n, _ in b]
            np.testing.assert_allclose([d for _, d in a], [d for _, d in b], atol=1e-9)
            touching += any(d < 0 and n[0].startswith("opponent") or
                            n[1].startswith("opponent") and d < 0 for n, d in a)
    assert touching > 5          # the postures do go into the moved opponent
    # The base model still has its opponent where it was.
    q = postures[0]
    assert _distances(base, q, None) != _distances(moved, q, None)


@pytest.mark.parametrize("shift", SHIFTS)
def test_a_moved_model_has_a_fresh_ones_path_pairs_and_verdicts(base, shift):
    moved, fresh = base.moved(shift), _fresh(base, shift)
    names = lambda m, ids: {m.pair_names(i) for i in ids}      # noqa: E731
    assert names(moved, moved.never_near_pairs()) == names(fresh, fresh.never_near_pairs())
    rng = np.random.default_rng(2)
    postures = _near_postures(fresh, 6, seed=3)
    verdicts = {"clear": 0, "refused": 0}
    for key in (None, "men", "do", follow_through_context("kote", FOLLOW_THROUGH_MEETS[0])):
        entries = fresh.arm_self_entries()
        pm, pf = path_pairs(moved, key, entries), path_pairs(fresh, key, entries)
        assert [moved.pair_names(i) for i in pm.ids] == [fresh.pair_names(i) for i in pf.ids]
        for q in postures:
            p, R = forward_kinematics(q, moved.robot.link_lengths_m)
            np.testing.assert_allclose(pm.lower_bounds(p, R), pf.lower_bounds(p, R),
                                       atol=1e-9)
        # Swings from a posture clear of everything to one near the opponent.
        for q in postures:
            q0 = rng.uniform(fresh.lower_true, fresh.upper_true)
            traj = PiecewisePolynomial.FirstOrderHold([0.0, 0.5], np.column_stack([q0, q]))
            out = []
            for m in (moved, fresh):
                try:
                    n, closest, pair = check_collisions(m, traj, key)
                    out.append(("clear", n, round(closest, 9), pair))
                except PathCollisionError as e:
                    out.append(("refused", str(e)))
            assert out[0] == out[1]
            verdicts[out[0][0]] += 1
    assert verdicts["clear"] > 0 and verdicts["refused"] > 0


def test_a_model_moved_twice_is_the_sum_of_its_moves_and_bad_shifts_raise(base):
    twice = base.moved(SHIFTS[0]).moved(SHIFTS[1])
    fresh = _fresh(base, np.add(*SHIFTS))
    for q in _near_postures(fresh, 4, seed=5):
        for key in ("kote", ("men", "seen")):
            a, b = _distances(twice, q, key), _distances(fresh, q, key)
            assert [n for n, _ in a] == [n for n, _ in b]
            np.testing.assert_allclose([d for _, d in a], [d for _, d in b], atol=1e-9)
    with pytest.raises(ValueError, match="3 finite"):
        base.moved([0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="no opponent"):
        PlanningModel(RobotParams()).moved([0.01, 0.0, 0.0])


@pytest.mark.parametrize("technique", ["kote", "do"])
def test_a_strike_planned_in_a_moved_model_is_the_one_planned_in_a_fresh_model(
        base, technique):
    """Its IK programs hold the moved contexts: the plan is a fresh model's (the same
    swing, to the same contact)."""
    shift = (0.0, -0.03, 0.02)
    moved, fresh = base.moved(shift), _fresh(base, shift)
    request = StrikeRequest(technique, [float(v) for v in fresh.target_centre_O_to_A(technique)])
    plans = [try_plan_strike(request, model=m) for m in (moved, fresh)]
    assert all(isinstance(p, StrikePlan) for p in plans), plans
    a, b = plans[0], plans[1]
    assert a.duration_s == pytest.approx(b.duration_s, abs=1e-9)
    t = np.linspace(0.0, a.duration_s, 50)
    np.testing.assert_allclose(a.trajectory.vector_values(t), b.trajectory.vector_values(t),
                               atol=1e-6)
    assert a.contact_time_s == pytest.approx(b.contact_time_s, abs=1e-9)
