"""The path collision check: conservative advancement along a timed swing in one
collision-filtered context of the planning model.

Two bodies d apart cannot touch while their relative motion moves no point more
than d - clearance; `BodyMotion` bounds that motion from the package's
forward kinematics at every dense sample, the broad phase (`broad_phase.PathPairs`)
bounds the distances, and SceneGraph answers for the pairs near enough to matter.
"""

from __future__ import annotations

import numpy as np

from shunjun_drake.errors import UnreachableTargetError
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.broad_phase import UnlistedPairError, path_pairs
from shunjun_drake.planning.kernels import corner_steps, far_limits, first_exceeding
from shunjun_drake.planning.opponent_path import OpponentPath
from shunjun_drake.planning.spline import sample_times

#: Clearance the swing keeps from everything it may not touch [m].
CLEARANCE_M = 0.001
#: Spacing of the samples the motion bounds are computed at [s]. The motion within a
#: step is covered by the largest one-sample step (`BodyMotion`'s slack), which grows
#: with the spacing and shortens every budget by as much; at 2 ms the forward
#: kinematics and the bounds cost half of 1 ms's, for ~2 % more queries (the planning
#: benchmark grid's 144 checks: the same verdicts as at 1 ms).
CHECK_DT_S = 2e-3
#: Pairs whose bounding-volume distance is beyond this count as this far: no query [m]
#: (the closest distance a check reports is capped here too).
CAP_M = 0.03
#: Pairs nearer than this are re-queried on their own, with their own budgets [m].
#: (3 cm / 1 cm: ~15 % less CPU per check than 5 cm / 2.5 cm over the planning
#: benchmark grid's 144 checks, the same verdicts; the arm's own neighbouring links
#: sit 3-5 cm apart and were queried at every full query.)
FINE_M = 0.01


class PathCollisionError(UnreachableTargetError):
    """The swing would touch something other than the intended target."""


class BodyMotion:
    """How far any point of each arm geometry moves from sample i on [m] (in A, or
    relative to a lower arm body), from the package's vectorised forward kinematics at every
    sample (true angles q, N x 5).

    Between two samples a rigid motion moves a point x by an affine function of x,
    so no point of a geometry moves farther than the farthest corner of its bounding
    box (`kernels.corner_steps`). Summed over the samples from i to m,
    plus the largest one-sample step (the motion between two samples), that bounds
    the swept motion; the sums are cumulative, so where a budget runs out is one
    comparison of each later sample against a threshold (`kernels.first_exceeding`).
    """

    def __init__(self, st: np.ndarray):
        """st[m, f]: bound on entry f's motion from sample m to m + 1 [m], (N-1, F)."""
        n, num = len(st) + 1, st.shape[1]
        # arc[m, f]: the bound summed from sample 0 to m (the motion from i to m is at
        # most arc[m] - arc[i]); plus the largest one-sample step, for the motion
        # between samples.
        self._arc = np.concatenate([np.zeros((1, num)), np.cumsum(st, axis=0)])
        self._slack = st.max(axis=0) if len(st) else np.zeros(num)
        self.n = n

    @classmethod
    def of_arm(cls, model, q: np.ndarray, self_pairs, moved: np.ndarray | None = None
               ) -> BodyMotion:
        """One entry per arm geometry (the motion in A of its bounding box: the bound
        for obstacle pairs), then one per (a, g) in self_pairs, arm body a below the
        body of geometry g (the motion of g's bounding box in body a's frame: the
        bound for the arm's own pairs, a geometry of body a against g). Each step is
        the farthest any corner of the box moves (a point's motion is affine in the
        point, so its length is largest at a corner). `moved` (N-1,): how far the
        opponent moves in each step [m] (an OpponentPath's), added to every arm
        geometry's step in A: the bound on their relative motion."""
        p, R = forward_kinematics(q, model.robot.link_lengths_m)
        body = np.asarray(model.geometry_spheres()[1], dtype=np.int64)
        a = np.array([k for k, _ in self_pairs], dtype=np.int64)
        g = np.array([k for _, k in self_pairs], dtype=np.int64)
        steps = corner_steps(p, R, body, model.geometry_corners(), a, g)
        if moved is not None:
            steps[:, :len(body)] += np.asarray(moved, float)[:, None]
        motion = cls(steps)
        motion.p, motion.R = p, R          # the samples' kinematics, for the lower bounds
        return motion

    def first_exceeding(self, i: int, limits: np.ndarray) -> int:
        """The first sample m > i where some entry f's bound from i exceeds limits[f]
        (entries with an infinite limit never do)."""
        if i + 1 >= self.n:
            return self.n
        return int(first_exceeding(self._arc, self._slack, i, limits))


def check_posture(model, q_true, target, *, clearance_m: float = CLEARANCE_M) -> None:
    """Raise PathCollisionError when a pair is within clearance_m at one posture (true
    angles) in target's context: the pair the path check refuses on any swing that
    passes there (it watches every unfiltered pair of the arm but those proven apart,
    and queries the last sample), at the cost of one query: the path check's own
    pairs (`broad_phase.PathPairs`), a SceneGraph distance for each whose bound is
    within clearance_m."""
    near = pairs_within(model, q_true, target, clearance_m)
    if near:
        d, ids = min(near, key=lambda p: p[0])
        a, b = model.pair_names(ids)
        raise PathCollisionError(f"the swing ends with {a} {d * 1e3:.1f} mm from {b} "
                                 f"(clearance {clearance_m * 1e3:.1f} mm); refused")


def pairs_within(model, q_true, target, distance_m: float) -> list:
    """[(distance, (id a, id b))] of the unfiltered pairs within distance_m at one posture
    (true angles) in target's context, ids in the order of their values (as
    `PlanningModel.close_pairs` gives them): the path check's broad phase and a
    SceneGraph distance for each pair its bound leaves, not a query of every pair. The
    pairs the model proves never near (`never_near_pairs`) are left out: none is listed
    nearer than NEVER_NEAR_M."""
    q = np.atleast_2d(np.asarray(q_true, float))
    try:
        near = _pairs_within(model, q, target, model.arm_self_entries(), distance_m)
    except UnlistedPairError:
        body = model.geometry_spheres()[1]
        near = _pairs_within(model, q, target, [(k, g) for g in range(len(body))
                                                for k in range(body[g])], distance_m)
    return [(float(d), ids if ids[0].get_value() < ids[1].get_value() else ids[::-1])
            for d, ids in near]


def _pairs_within(model, q, target, self_keys, distance_m: float):
    """[(distance, ids)] of the path check's pairs within distance_m at posture q (1 x 5)."""
    pairs = path_pairs(model, target, self_keys)
    p, R = forward_kinematics(q, model.robot.link_lengths_m)
    near = np.flatnonzero(pairs.lower_bounds(p[0], R[0]) < distance_m)
    if not len(near):
        return []
    ctx = model.plant_context(target)
    model.plant.SetPositions(ctx, q[0])
    query = model.plant.get_geometry_query_input_port().Eval(ctx)
    out = [(query.ComputeSignedDistancePairClosestPoints(*pairs.ids[k]).distance, pairs.ids[k])
           for k in near.tolist()]
    return [(d, ids) for d, ids in out if d < distance_m]


def check_collisions(model, traj, target: str | None, *, clearance_m: float = CLEARANCE_M,
                     dt_s: float = CHECK_DT_S, cap_m: float = CAP_M, fine_m: float = FINE_M,
                     opponent_path: OpponentPath | None = None):
    """Conservative advancement along traj (true angles); see `_check_collisions`.

    `opponent_path`: where the opponent is (translated from the model's placement) at
    each time of traj; None: where the model places it throughout."""
    kw = dict(clearance_m=clearance_m, dt_s=dt_s, cap_m=cap_m, fine_m=fine_m)
    if opponent_path is not None and (model.opponent is None or opponent_path.still()):
        opponent_path = None
    try:
        return _check_collisions(model, traj, target, opponent_path=opponent_path, **kw)
    except UnlistedPairError:
        return _check_collisions(model, traj, target, all_self_pairs=True,
                                 opponent_path=opponent_path, **kw)
    finally:
        if opponent_path is not None:     # the context's opponent back where the model has it
            model.place_opponent_shifted(model.plant_context(target), np.zeros(3))


def _check_collisions(model, traj, target: str | None, *, clearance_m: float, dt_s: float,
                      cap_m: float, fine_m: float, all_self_pairs: bool = False,
                      opponent_path: OpponentPath | None = None):
    """Conservative advancement along traj (true angles) in target's filtered context.

    Two bodies d apart cannot touch while their relative motion moves no point
    more than d - clearance. That motion is bounded from the forward kinematics at
    every dense sample (`BodyMotion`): for an obstacle against an arm geometry, how
    far the farthest corner of its bounding box has moved in A since the query;
    between a geometry of arm body a and one of a higher body b, how far the
    latter's corners have moved in a's frame. So each distance query certifies the
    path up to the first sample where some pair's bound is used up, and the next
    query goes there.

    Coarse then fine: a full query looks at every watched pair (`PathPairs`:
    unfiltered, and not proven apart over the joint limits): those whose
    bounding-volume distance is beyond cap_m count as that far, the others get a
    SceneGraph distance each. It certifies the pairs farther than fine_m for as long
    as their budget from that sample lasts; meanwhile only the pairs nearer than
    fine_m are re-queried, with their own, shorter budgets. When the far budget
    runs out, the next query is a full one again.

    A moving opponent (`opponent_path`): each query places it where the path has it at
    that sample, the broad phase's bounds of its pairs are lowered by how far that is
    from the model's placement, and each step of the opponent is added to the arm's
    motion bounds in A (the two bodies' relative motion).
    Returns (queries, closest distance, pair names); raises PathCollisionError.
    """
    t = sample_times(traj, dt_s)
    q = traj.vector_values(t).T
    geometry, body = model.geometry_spheres()[:2]
    num_geometries = len(geometry)
    # The arm's own pairs the filter lets through; every one, should another turn up.
    self_keys = (model.arm_self_entries() if not all_self_pairs else
                 [(k, g) for g in range(num_geometries) for k in range(body[g])])
    shift = moved = None
    if opponent_path is not None:
        shift = opponent_path.at(t)
        moved = np.linalg.norm(np.diff(shift, axis=0), axis=1)
    motion = BodyMotion.of_arm(model, q, self_keys, moved)
    num_entries = num_geometries + len(self_keys)
    ctx = model.plant_context(target)
    plant = model.plant
    port = plant.get_geometry_query_input_port()
    state = dict(closest=cap_m, ids=None)
    pairs_watched = path_pairs(model, target, self_keys)
    ids, cols = pairs_watched.ids, pairs_watched.cols
    opponent_pairs = (pairs_watched.with_obstacles(model.opponent_geometries)
                      if shift is not None else None)
    n = len(t)

    def place(i):
        plant.SetPositions(ctx, q[i])
        if shift is not None:
            model.place_opponent_shifted(ctx, shift[i])

    def full_query(i):
        """([(d, entry, ids)] of every pair whose lower bound is within cap_m, queried at
        sample i; the entries' limits from the others' lower bounds, all >= cap_m)."""
        lb = pairs_watched.lower_bounds(motion.p[i], motion.R[i])
        if shift is not None:
            lb = lb - opponent_pairs * float(np.linalg.norm(shift[i]))
        limits, near = far_limits(lb, cols, cap_m, num_entries)
        place(i)
        query = port.Eval(ctx)
        out = [(query.ComputeSignedDistancePairClosestPoints(*ids[k]).distance, int(cols[k]),
                ids[k]) for k in near.tolist()]
        return out, limits - clearance_m

    def budget(pairs, i, limits):
        """Fold pairs [(d, entry, ids)] at sample i into the entries' limits."""
        for d, c, ids in pairs:
            if d < state["closest"]:
                state["closest"], state["ids"] = d, ids
            if d < clearance_m:
                a, b = model.pair_names(ids)
                raise PathCollisionError(
                    f"the swing brings {a} within {d * 1e3:.1f} mm of {b} at "
                    f"t = {t[i]:.3f} s (clearance {clearance_m * 1e3:.1f} mm); refused")
            if d - clearance_m < limits[c]:
                limits[c] = d - clearance_m

    i, queries = 0, 0
    while True:
        # Full query at i: the far pairs' budget runs from here to j_far.
        pairs, limits = full_query(i)
        queries += 1
        near = [p for p in pairs if p[0] < fine_m]
        budget([p for p in pairs if p[0] >= fine_m], i, limits)
        j_far = motion.first_exceeding(i, limits)
        while True:
            j = j_far
            if near:
                limits = np.full(num_entries, np.inf)
                budget(near, i, limits)
                j = min(j, motion.first_exceeding(i, limits))
            if i == n - 1:
                return queries, state["closest"], (model.pair_names(state["ids"])
                                                   if state["ids"] else None)
            i = min(max(j - 1, i + 1), n - 1)
            if i >= j_far - 1 or not near:
                break
            # Fine query: only the near pairs, each on its own.
            place(i)
            query = port.Eval(ctx)
            near = [(query.ComputeSignedDistancePairClosestPoints(*ids).distance, c, ids)
                    for _, c, ids in near]
            queries += 1
