"""The rest of the arm under the hit probability's errors: when each draw's true arm first
touches something other than the opponent's parts that the shinai kernel judges.

`probability.judge_draws` judges the shinai's shaft and valid part against the
opponent. The truth's zero offsets and lengths also move the rest of the arm: a plan
that keeps its 1 mm clearance between the forearm and our stand's shoulder servo, or
between the upper arm and the forearm, can touch in a truth whose elbow sits a few
mrad off (the rules' breakage; the hit judge's foul), and the tsuba, hilt, wrist and
forearm can meet the opponent. Those pairs are few and their distances smooth, so they
are linearised: at every sample of the swing each pair within the errors' reach gives
its signed distance d and its gradient in the joint angles, the link lengths and the
opponent's shift (Drake's closest points, the package's joint axes), and draw k first
touches it where d + g . errors_k reaches 0 (placed between samples by the linear
interpolation of that value).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from shunjun_drake import scene
from shunjun_drake.kinematics import forward_kinematics, joint_axes_in_A
from shunjun_drake.planning.model import NEVER_NEAR_M
from shunjun_drake.planning.probability_kernels import FOUL, MISS, WRONG_PART
from shunjun_drake.rules import TARGET_KINDS
from shunjun_drake.scene.measured import MARGIN_SUFFIX

#: A full distance query every this many samples; the pairs it lists within reach plus
#: the most the arm can move until the next are queried alone at the samples between.
QUERY_STRIDE = 5
#: Finite-difference step of the link lengths [m].
_LENGTH_STEP_M = 1e-4
#: The shinai geometries the shinai kernel judges against the opponent.
KERNEL_PARTS = (scene.SHINAI_VALID, "shinai_shaft")


def _origin_length_jacobian(robot, q_true) -> np.ndarray:
    """d p_body / d lengths3 in A, (T, 5 bodies, 3, 3): how the three sums move each arm
    body's origin (a body's geometry moves with its origin)."""
    p0 = forward_kinematics(q_true, robot.link_lengths_m)[0][:, :5]
    out = np.empty(p0.shape + (3,))
    for i, name in enumerate(("upper_arm_m", "lower_arm_m", "wrist_to_tip_m")):
        longer = dataclasses.replace(robot, **{name: getattr(robot, name) + _LENGTH_STEP_M})
        p1 = forward_kinematics(q_true, longer.link_lengths_m)[0][:, :5]
        out[..., i] = (p1 - p0) / _LENGTH_STEP_M
    return out


#: A pair end that is the opponent's (else an arm body index, or -1: static).
OPPONENT = -2


def _row(i, pair, query, verdict, ends):
    """(sample, distance, normal from B to A in W, end A, end B, verdict, pair) of one
    pair at sample i; `ends` says what each end is (an arm body index, OPPONENT, or -1:
    our stand, camera, floor); an end is (that, its closest point in W for an arm body)."""
    out = []
    for end, gid, p_G in ((ends[0], pair.id_A, pair.p_ACa), (ends[1], pair.id_B, pair.p_BCb)):
        out.append((end, query.GetPoseInWorld(gid) @ np.asarray(p_G, float)
                    if end >= 0 else None))
    return (i, float(pair.distance), np.asarray(pair.nhat_BA_W, float), out[0], out[1],
            verdict, (pair.id_A, pair.id_B))


class ArmPairs:
    """Every pair of the arm with our stand, camera and floor, with its own other links,
    and (apart from the shinai's shaft and valid part) with the opponent, along a
    swing: linearised distances at the samples (see the module docstring).

    Args:
        model: the PlanningModel the plan was made in.
        q_true: (T, 5) the plan's true angles at the samples.
        reach_m: pairs farther than this at a sample are left out there.
        opponent_shift_A: where the judged opponent is relative to the model's (the
            shinai kernel's solids are moved to the aimed target) [m].
    """

    def __init__(self, model, q_true: np.ndarray, reach_m: float, opponent_shift_A):
        plant, robot = model.plant, model.robot
        ctx = model.plant_context(None)
        self._model = model
        # How far any point of each arm body moves from a sample: its origin's move plus its
        # farthest geometry corner's distance times the turn of the joints below it.
        p_all, R_all = forward_kinematics(q_true, robot.link_lengths_m)
        p = p_all[:, :5]
        body = model.geometry_spheres()[1]
        corners = np.linalg.norm(model.geometry_corners(), axis=-1).max(axis=1)
        radius = np.array([corners[body == k].max(initial=0.0) for k in range(5)])
        never = model.never_near_pairs() if reach_m < NEVER_NEAR_M else set()
        arm_body, names = model._arm_body, model.geometry_names
        rows = []
        kinds = {}          # pair -> (its verdict or None: not watched, what its ends are)
        for i0 in range(0, len(q_true), QUERY_STRIDE):
            span = slice(i0, min(i0 + QUERY_STRIDE, len(q_true)))
            turn = np.cumsum(np.abs(q_true[span] - q_true[i0]), axis=1)       # (S, 5)
            # move[j, k]: how far body k's points move from sample i0 to i0 + j (a static
            # geometry: column 5, not at all)
            move = np.zeros((span.stop - span.start, 6))
            move[:, :5] = np.maximum.accumulate(
                np.linalg.norm(p[span] - p[i0], axis=-1) + turn * radius, axis=0)
            plant.SetPositions(ctx, q_true[i0])
            query = plant.get_geometry_query_input_port().Eval(ctx)
            listed = []
            for pair in query.ComputeSignedDistancePairwiseClosestPoints(
                    reach_m + 2 * float(move[-1].max())):
                key = (pair.id_A, pair.id_B)
                info = kinds.get(key)
                if info is None:
                    ends = tuple(arm_body.get(g, OPPONENT if names[g][0] ==
                                              scene.OPPONENT_MODEL_NAME else -1) for g in key)
                    info = kinds[key] = (None if key in never or key[::-1] in never
                                         else self._verdict(*key), ends)
                verdict, ends = info
                ka, kb = (e if e >= 0 else 5 for e in ends)
                if verdict is None:
                    continue
                if pair.distance <= reach_m:
                    rows.append(_row(i0, pair, query, verdict, ends))
                # the samples after i0 at which the pair may be within reach
                near = pair.distance - move[1:, ka] - move[1:, kb] <= reach_m
                if near.any():
                    listed.append((pair.id_A, pair.id_B, (verdict, ends), near))
            for j in range(1, span.stop - span.start):
                todo = [(a, b, v) for a, b, v, near in listed if near[j - 1]]
                if not todo:
                    continue
                plant.SetPositions(ctx, q_true[i0 + j])
                query = plant.get_geometry_query_input_port().Eval(ctx)
                for a, b, (verdict, ends) in todo:
                    pair = query.ComputeSignedDistancePairClosestPoints(a, b)
                    if pair.distance <= reach_m:
                        rows.append(_row(i0 + j, pair, query, verdict, ends))
        self.samples = len(q_true)
        self._shift0 = np.asarray(opponent_shift_A, float)
        self._sample = np.array([r[0] for r in rows], dtype=np.int64)
        self._distance = np.array([r[1] for r in rows])
        self._verdicts = np.array([r[5] for r in rows], dtype=np.int64)
        self._gradient = self._gradients(model, rows, p_all, R_all,
                                         _origin_length_jacobian(robot, q_true))
        # previous[r]: the same pair's row at the sample before (-1: not within reach then)
        where = {(r[6], r[0]): n for n, r in enumerate(rows)}
        self._previous = np.array([where.get((r[6], r[0] - 1), -1) for r in rows],
                                  dtype=np.int64)
        #: Rows (pairs within reach at a sample) over the swing.
        self.rows = len(rows)

    @staticmethod
    def _gradients(model, rows, p, R, dp_dL) -> np.ndarray:
        """(R, 11): each row's distance gradient in the offsets (5), lengths (3) and the
        opponent's shift (3): a point x of arm body k moves by axis_j x (x - p_j) per
        radian of each joint j <= k and by dp_dL[k] per metre of the lengths; an
        opponent's point by the shift."""
        g = np.zeros((len(rows), 11))
        if not rows:
            return g
        X_AW = model.X_WA.inverse()
        R_AW = X_AW.rotation().matrix()
        i = np.array([r[0] for r in rows], dtype=np.int64)
        n_A = np.array([r[2] for r in rows]) @ R_AW.T            # from B towards A, in A
        axes = joint_axes_in_A(R)                                 # (T, 5, 3)
        for end, sign in ((3, 1.0), (4, -1.0)):
            body = np.array([r[end][0] for r in rows], dtype=np.int64)
            arm = body >= 0
            if arm.any():
                x_A = (np.array([r[end][1] for r in rows if r[end][0] >= 0]) @ R_AW.T
                       + X_AW.translation())
                ia, ka, na = i[arm], body[arm], n_A[arm]
                lever = np.cross(axes[ia], x_A[:, None, :] - p[ia, :5])      # (r, 5, 3)
                below = np.arange(5)[None, :] <= ka[:, None]
                g[arm, :5] += sign * np.einsum("rjc,rc->rj", lever, na) * below
                g[arm, 5:8] += sign * np.einsum("rc,rcl->rl", na, dp_dL[ia, ka])
            opponent = np.array([r[end][0] == OPPONENT for r in rows])
            g[opponent, 8:] += sign * n_A[opponent]
        return g

    def _verdict(self, a, b):
        """How a touch of pair (a, b) is judged (FOUL, WRONG_PART), or None: not the arm's,
        or the shinai kernel's (the shaft and valid part against the opponent, which also
        leaves out a measured opponent's obstacle twins)."""
        names, arm_body = self._model.geometry_names, self._model._arm_body
        if a not in arm_body and b not in arm_body:
            return None
        other = [names[g] for g in (a, b) if g not in arm_body]
        if other and other[0][0] == scene.OPPONENT_MODEL_NAME:
            arm_part = names[a if a in arm_body else b][1]
            if arm_part in KERNEL_PARTS or other[0][1].endswith(MARGIN_SUFFIX):
                return None
            if other[0][1] in TARGET_KINDS and arm_part in scene.SHINAI_OTHER:
                return WRONG_PART
        return FOUL

    def first_touch(self, shift, d_len, d_off) -> tuple[np.ndarray, np.ndarray]:
        """(when, verdict), each (n,): the first (fractional) sample at which draw k's arm
        touches one of the pairs (self.samples: never), and the verdict of that touch
        (FOUL, or WRONG_PART for the tsuba or hilt on a target; MISS: never)."""
        shift, d_len, d_off = (np.atleast_2d(np.asarray(a, float)) for a in (shift, d_len, d_off))
        n = len(shift)
        when = np.full(n, float(self.samples))
        verdict = np.full(n, MISS, dtype=np.int64)
        if not self.rows:
            return when, verdict
        errors = np.concatenate([d_off, d_len, shift + self._shift0], axis=1)   # (n, 11)
        value = self._distance[None] + errors @ self._gradient.T                # (n, R)
        touching = value <= 0.0
        first_sample = np.where(touching, self._sample[None], self.samples).min(axis=1)
        for k in np.flatnonzero(first_sample < self.samples):
            rows = np.flatnonzero(touching[k] & (self._sample == first_sample[k]))
            r = rows[np.argmin(self._verdicts[rows] != FOUL)]     # a foul before a wrong part
            frac, before = 1.0, self._previous[r]
            if before >= 0 and value[k, before] > 0.0:
                frac = value[k, before] / (value[k, before] - value[k, r])
            when[k] = max(first_sample[k] - 1 + frac, 0.0)
            verdict[k] = self._verdicts[r]
        return when, verdict
