"""The tracking planner plans against the opponent where the tracks put it, not where the
survey left it (planning/moving.py: opponent_shift_A, the moved model, shifted obstacles)."""

import dataclasses
import types

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from shunjun_drake import scene
from shunjun_drake.geometry import ObstacleBox, ObstacleSet
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.moving import (
    LeadOptions,
    TrackingStrikePlanner,
    opponent_shift_A,
    rounded_shift,
    shifted_obstacles,
)
from shunjun_drake.planning.strike import StrikeRequest
from shunjun_drake.robot import RobotParams
from shunjun_drake.tracking import MultiTargetTracker
from shunjun_drake.tracking.prediction import TargetPrediction

KINDS = ("men", "kote", "do")


@pytest.fixture(scope="module")
def model():
    return PlanningModel(RobotParams(), opponent=scene.OpponentPlacement())


def _tracks(model, shift, *, speed_A=(0.0, 0.0, 0.0), off=None):
    """kind -> Track of the model's targets moved by `shift` (and `off`: kind -> its own
    offset), seen at 20 Hz over the last second (moving at speed_A), up to t = 0."""
    tracker = MultiTargetTracker()
    cov = np.eye(3) * 0.002 ** 2
    off = off or {}
    for t in np.arange(-1.0, 1e-9, 0.05):
        tracker.update(t, [types.SimpleNamespace(
            kind=k, position_A=(model.target_centre_O_to_A(k) + shift + off.get(k, 0.0)
                                + np.asarray(speed_A) * t),
            covariance_A=cov) for k in KINDS])
    return {k: tracker.best(k) for k in KINDS}


def _opponent_gap_m(model, plan, target):
    """The swing's closest approach (up to its contact) to any opponent geometry the
    target's filter does not let the shinai touch, in `model` [m] (negative: inside)."""
    best = 1.0
    for t in np.arange(0.0, plan.contact_time_s, 0.002):
        q = model.to_true(plan.trajectory.value(t).ravel())
        for d, _, ids in model.close_pairs(q, target, 0.05):
            if any(n.startswith("opponent::") for n in model.pair_names(ids)):
                best = min(best, d)
    return best


def test_one_target_tracked_off_its_surveyed_centre_does_not_move_a_still_opponent(model):
    """Member 3's kote was detected 11 mm off its surveyed centre while the opponent stood
    still: the mean of the three moves the model 3.7 mm, the median leaves it where it
    stands."""
    off = {"kote": np.array([0.0004, -0.0078, 0.0080])}
    still = [TargetPrediction(k, model.target_centre_O_to_A(k) + off.get(k, 0.0),
                              np.eye(3) * 1e-6, np.zeros(3), 0.0) for k in KINDS]
    assert np.abs(opponent_shift_A(model, still)).max() < 1e-12
    # ... and a sway of the whole opponent, with the kote off by as much, is followed.
    d = np.array([0.0, -0.004, 0.0])
    swayed = [dataclasses.replace(p, position_A=p.position_A + d) for p in still]
    np.testing.assert_allclose(opponent_shift_A(model, swayed), d, atol=1e-12)


def test_the_default_grid_moves_the_model_within_a_millimetre_of_the_shift():
    """The shift's grid rounding is lost from the ~1 mm clearance: a 4 mm sway (member
    4's body when a do strike met it) moves the model, to within 1 mm each axis."""
    grid = LeadOptions().shift_grid_m
    for shift in (np.array([0.0, 0.004, 0.0]), np.array([-0.0031, 0.0047, 0.0012])):
        cell = np.asarray(rounded_shift(shift, grid), float) * grid
        assert np.abs(cell - shift).max() <= 0.001 + 1e-12


def test_the_shift_is_the_tracked_targets_median_displacement_and_moves_every_part(model):
    d = np.array([0.03, -0.01, 0.02])
    predictions = [TargetPrediction(k, model.target_centre_O_to_A(k) + d + 0.001 * (i - 1),
                                    np.eye(3) * 1e-6, np.zeros(3), 0.0)
                   for i, k in enumerate(KINDS)]
    np.testing.assert_allclose(opponent_shift_A(model, predictions), d, atol=1e-12)
    assert np.all(opponent_shift_A(model, []) == 0)
    assert rounded_shift(d, 0.01) == (3, -1, 2) and rounded_shift(d, 0.0) == ()
    moved = model.moved(d)
    for k in KINDS:
        np.testing.assert_allclose(moved.target_centre_O_to_A(k),
                                   model.target_centre_O_to_A(k) + d, atol=1e-12)
    # The plant's own geometry moved with it: the body's pose in A, by d.
    def body_A(m):
        ctx = m.plant_context(None)
        query = m.plant.get_geometry_query_input_port().Eval(ctx)
        gid = m._geometry(scene.OPPONENT_MODEL_NAME, "body")
        return (m.X_WA.inverse() @ query.GetPoseInWorld(gid)).translation()
    np.testing.assert_allclose(body_A(moved) - body_A(model), d, atol=1e-12)
    # Seen boxes are moved by a translation and keep their size.
    box = ObstacleBox(centre=np.array([0.0, 0.1, 0.3]), axes=np.eye(3),
                      half_extents=np.array([0.02, 0.03, 0.04]))
    seen = ObstacleSet((box,), "A", 0.0, True)
    move = np.array([0.02, -0.01, 0.0])
    np.testing.assert_allclose(shifted_obstacles(seen, move).boxes[0].centre,
                               box.centre + move, atol=1e-12)
    np.testing.assert_allclose(shifted_obstacles(seen, move).boxes[0].half_extents,
                               box.half_extents, atol=1e-12)


def _plan(model, technique, shift, grid_m, off=None):
    planner = TrackingStrikePlanner(model, lead=LeadOptions(shift_grid_m=grid_m), warm=False)
    simulator = Simulator(planner)
    context = simulator.get_mutable_context()
    planner.GetInputPort("request").FixValue(context, StrikeRequest(
        technique, list(model.target_centre_O_to_A(technique)), "", 1))
    planner.GetInputPort("tracks").FixValue(context, _tracks(model, shift, off=off))
    simulator.AdvanceTo(0.015)
    return planner.GetOutputPort("plan_figures").Eval(context)


@pytest.mark.parametrize("technique, shift", [("kote", (0.0, -0.06, 0.0)),
                                              ("do", (0.0, 0.0, -0.06))])
def test_a_moved_opponent_is_planned_around_where_the_stale_model_would_hit_it(
        model, technique, shift):
    """The opponent 6 cm from where the model stands: without the shift the swing is
    planned through the moved opponent (its tsuba, its body); with it the planner plans
    a swing clear of the moved opponent, or refuses the strike."""
    shift = np.asarray(shift)
    moved = model.moved(shift)
    stale = _plan(model, technique, shift, 0.0)
    assert stale.ok and "opponent_shift_A" in stale.plan.figures["lead"]
    assert _opponent_gap_m(moved, stale.plan, technique) < -0.005     # into the moved one
    fresh = _plan(model, technique, shift, 0.01)
    if fresh.ok:
        np.testing.assert_allclose(fresh.plan.figures["lead"]["opponent_shift_A"], shift,
                                   atol=1e-9)
        assert _opponent_gap_m(moved, fresh.plan, technique) > 0.0009  # the 1 mm clearance
    else:
        assert "cannot strike" in fresh.message
    assert technique != "kote" or fresh.ok      # kote: a clear swing exists, and is found


def test_a_moving_target_predicted_too_loosely_is_not_struck(model):
    """Tracks moving 10 cm/s with no sway to explain them are predicted by their Kalman
    filters, uncertain by far more than 3 cm at a contact half a second on: the strike is
    refused ("uncertain", the selector chooses again); the same prediction of a still
    opponent, or with the bound loosened, is struck."""
    tracks = _tracks(model, np.zeros(3), speed_A=(0.0, 0.1, 0.0))
    sigma = tracks["men"].predict(0.5).sigma_m
    assert sigma > 0.03

    def plan(lead, tracks):
        planner = TrackingStrikePlanner(model, lead=lead, warm=False)
        simulator = Simulator(planner)
        context = simulator.get_mutable_context()
        planner.GetInputPort("request").FixValue(context, StrikeRequest(
            "men", list(model.target_centre_O_to_A("men")), "", 1))
        planner.GetInputPort("tracks").FixValue(context, tracks)
        simulator.AdvanceTo(0.015)
        return planner.GetOutputPort("plan_figures").Eval(context)

    refused = plan(LeadOptions(), tracks)
    assert not refused.ok and "uncertain by" in refused.message
    assert plan(LeadOptions(max_sigma_m=1.0), tracks).ok
    assert plan(LeadOptions(min_speed_m_s=0.5), tracks).ok     # "still": no bound


def test_a_still_opponent_is_aimed_at_the_surveyed_centre_a_moved_one_at_its_track(model):
    """Member 3's still do was tracked 15 mm off its surveyed centre (our arm hid part of
    it) and a strike aimed at the track met it with the shaft: an opponent standing where
    it was surveyed is aimed at the survey's centre; one that has moved 3 cm, at its
    track."""
    off = {"do": np.array([0.015, 0.0, 0.0])}
    still = _plan(model, "do", np.zeros(3), 0.002, off)
    assert still.ok
    np.testing.assert_allclose(still.plan.figures["lead"]["aim_A"],
                               model.target_centre_O_to_A("do"), atol=1e-9)
    shift = np.array([0.0, 0.03, 0.0])
    moved = _plan(model, "do", shift, 0.002, off)
    assert moved.ok
    np.testing.assert_allclose(moved.plan.figures["lead"]["aim_A"],
                               model.target_centre_O_to_A("do") + shift + off["do"],
                               atol=0.002)
