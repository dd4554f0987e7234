"""The path checks follow a moving opponent along its predicted path (planning/opponent_path.py):
each sample of a swing is judged against the opponent where it is at that time, the
way home included."""

import re
import types

import numpy as np
import pytest
from pydrake.trajectories import PiecewisePolynomial

from shunjun_drake import scene
from shunjun_drake.geometry import ObstacleBox, ObstacleSet
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.collision import PathCollisionError, check_collisions
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.moving import LeadOptions, opponent_path, opponent_shift_A
from shunjun_drake.planning.opponent_path import OpponentPath
from shunjun_drake.planning.planner import plan_strike, try_plan_strike
from shunjun_drake.planning.seen import check_seen_obstacles
from shunjun_drake.planning.strike import PlannerOptions, StrikePlan, StrikeRequest
from shunjun_drake.robot import RobotParams
from shunjun_drake.tracking import MultiTargetTracker

#: The kote plan's swing meets the opponent moved 15 mm toward us at t = 0.488 s (its
#: forearm, just before the kote); 3 cm down, its kote's side at 0.490 s.
TOWARD_US = np.array([-0.015, 0.0, 0.0])


@pytest.fixture(scope="module")
def model():
    return PlanningModel(RobotParams(), opponent=scene.OpponentPlacement())


@pytest.fixture(scope="module")
def kote(model):
    return plan_strike(StrikeRequest("kote", list(model.target_centre_O_to_A("kote")), "", 1),
                       model=model)


def _true(model, plan, t0, t1, dt=0.004):
    """The plan's true angles over [t0, t1] as a first-order hold."""
    ts = np.arange(t0, t1, dt)
    q = np.column_stack([model.to_true(plan.trajectory.value(t).ravel()) for t in ts])
    return PiecewisePolynomial.FirstOrderHold(ts, q)


def _verdict(fn):
    try:
        fn()
        return "clear"
    except PathCollisionError as e:
        return str(e)


def _held(shift, *, times=(0.0, 5.0), values=None):
    return OpponentPath(np.asarray(times, float),
                        np.array(values if values is not None else [shift] * len(times)))


@pytest.mark.parametrize("shift", [(-0.03, 0, 0), (0.03, 0, 0), (0, -0.03, 0), (0, 0.03, 0),
                                   (0, 0, -0.03), (0, 0, 0.03), tuple(TOWARD_US)])
def test_an_opponent_held_off_its_placement_is_judged_as_the_model_moved_there(
        model, kote, shift):
    """A path that holds the opponent 15-30 mm off where the model has it gives the
    verdict (the pair, the time) of the model moved there: three of these shifts touch."""
    traj = _true(model, kote, 0.0, kote.contact_time_s)
    shift = np.asarray(shift, float)
    moved = _verdict(lambda: check_collisions(model.moved(shift), traj, "kote"))
    followed = _verdict(lambda: check_collisions(model, traj, "kote",
                                                 opponent_path=_held(shift)))
    assert followed == moved
    # The check leaves the model's context as it found it.
    assert _verdict(lambda: check_collisions(model, traj, "kote")) == "clear"


def test_the_opponent_where_it_is_when_the_arm_passes_decides(model, kote):
    """The opponent 15 mm toward us only from 0.44 s on meets the swing at 0.488 s; held
    there only until 0.35 s (then back where the model has it), it does not: the swing is
    near it only at the end."""
    traj = _true(model, kote, 0.0, kote.contact_time_s)
    zero = np.zeros(3)
    late = _held(None, times=(0.0, 0.40, 0.44, 5.0), values=[zero, zero, TOWARD_US, TOWARD_US])
    early = _held(None, times=(0.0, 0.35, 0.40, 5.0), values=[TOWARD_US, TOWARD_US, zero, zero])
    verdict = _verdict(lambda: check_collisions(model, traj, "kote", opponent_path=late))
    assert "opponent::forearm" in verdict and "t = 0.48" in verdict, verdict
    assert _verdict(lambda: check_collisions(model, traj, "kote", opponent_path=early)) == "clear"


def test_the_way_home_is_checked_against_where_the_opponent_has_moved_by_then(model, kote):
    """The opponent where the model has it until the strike is over, then 15 mm toward
    us: the shipped plan's way home passes through it (the model moved there says so);
    planned with the path, the way home is refused (or another swing is found whose
    way home is clear of it), while the same path never touches the approach."""
    d = PlannerOptions().dwell_s
    approach_end = (kote.duration_s - d) / 2
    back_from = 2 * approach_end + d - kote.strike_time_s      # the strike posture, going home
    way_home = _true(model, kote, back_from, kote.duration_s)
    assert "opponent::" in _verdict(lambda: check_collisions(model.moved(TOWARD_US), way_home,
                                                             "kote"))
    zero = np.zeros(3)
    after = _held(None, times=(0.0, approach_end + d / 2, approach_end + d / 2 + 0.01, 9.0),
                  values=[zero, zero, TOWARD_US, TOWARD_US])
    request = StrikeRequest("kote", list(model.target_centre_O_to_A("kote")), "", 1)
    out = try_plan_strike(request, model=model, opponent_path=after)
    if isinstance(out, StrikePlan):
        d_end = (out.duration_s - d) / 2
        home = _true(model, out, 2 * d_end + d - out.strike_time_s, out.duration_s)
        assert _verdict(lambda: check_collisions(model.moved(TOWARD_US), home, "kote")) == \
            "clear"
        assert out.figures["way_home_clearance_m"] >= PlannerOptions().path_clearance_m
    else:
        assert "on the way home" in out.message, out.message


def test_seen_boxes_move_with_the_opponents_path(model, kote):
    """A seen box 2 cm from the swing: the path that brings it 3 cm nearer while the arm
    passes is refused as the box moved there is; the path away is clear."""
    traj = _true(model, kote, 0.0, kote.contact_time_s)
    ts = np.arange(0.0, kote.contact_time_s, 0.004)
    q = traj.vector_values(ts).T
    p, _ = forward_kinematics(q, model.robot.link_lengths_m)
    tip = p[len(ts) // 2, -1]                   # the shinai's far end mid-swing, in A
    up = np.array([0.0, 0.0, 1.0])
    box = ObstacleBox(centre=tip + 0.06 * up, axes=np.eye(3),
                      half_extents=np.array([0.02, 0.02, 0.02]))
    seen = ObstacleSet((box,), "A", 0.0, True)
    assert _verdict(lambda: check_seen_obstacles(model, traj, seen, clearance_m=0.001)) == \
        "clear"
    for sign in (-1.0, 1.0):
        shift = sign * 0.03 * up
        near = ObstacleSet((ObstacleBox(centre=box.centre + shift, axes=np.eye(3),
                                        half_extents=box.half_extents),), "A", 0.0, True)
        static = _verdict(lambda near=near: check_seen_obstacles(model, traj, near,
                                                                 clearance_m=0.001))
        followed = _verdict(lambda shift=shift: check_seen_obstacles(
            model, traj, seen, clearance_m=0.001, opponent_path=_held(shift)))
        # The same verdict (the box's centre in the message is where it was seen).
        assert re.sub(r"centre \[.*?\]", "", followed) == re.sub(r"centre \[.*?\]", "", static)
        assert (followed == "clear") == (sign > 0)


def test_the_tracking_planner_follows_the_tracks_predicted_path(model):
    """opponent_path: the tracks' median displacement at each plan time, less the model's
    shift; a still opponent has none (checked where the model has it)."""
    def tracks(speed):
        tracker = MultiTargetTracker()
        for t in np.arange(-1.0, 1e-9, 0.05):
            tracker.update(t, [types.SimpleNamespace(
                kind=k, position_A=model.target_centre_O_to_A(k) + np.array([0, speed, 0]) * t,
                covariance_A=np.eye(3) * 0.002 ** 2) for k in ("men", "kote", "do")])
        return {k: tracker.best(k) for k in ("men", "kote", "do")}
    lead = LeadOptions()
    assert opponent_path(model, tracks(0.0), 0.0, np.zeros(3), lead) is None
    moving = tracks(0.1)
    shift = np.array([0.0, 0.004, 0.0])
    path = opponent_path(model, moving, 0.0, shift, lead)
    assert path is not None and path.times_s[-1] >= lead.path_horizon_s - 1e-9
    for tau, atol in ((0.0, 1e-9), (0.32, 1e-9), (0.72, 1e-9), (0.3, 1e-4)):   # between: linear
        expected = opponent_shift_A(model, [tr.predict(tau) for tr in moving.values()]) - shift
        np.testing.assert_allclose(path.at([tau])[0], expected, atol=atol)
    assert path.at([0.5])[0][1] > 0.01          # it goes on moving sideways


def test_a_path_is_checked_for_shape_and_mirrors_onto_the_way_home():
    with pytest.raises(ValueError, match="K times"):
        OpponentPath(np.array([0.0, 1.0]), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="increase"):
        OpponentPath(np.array([1.0, 0.0]), np.zeros((2, 3)))
    path = OpponentPath(np.array([0.0, 1.0]), np.array([[0.0, 0, 0], [1.0, 0, 0]]))
    back = path.mirrored(about_s=1.5)             # tau -> 3 - tau
    np.testing.assert_allclose(back.at([2.0, 2.5, 3.0])[:, 0], [1.0, 0.5, 0.0])
    assert not path.still() and OpponentPath(np.array([0.0]), np.zeros((1, 3))).still()
