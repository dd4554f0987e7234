"""How likely a planned strike is to land: P(valid hit) under what is uncertain.

Three errors move the truth away from what the plan believes, each a zero-mean
Gaussian given by its covariance (`StrikeUncertainty`):

* the calibration's 15 parameters (calibration/model.py's layout and its
  covariance): the camera map (rotation, translation, scales) moves where a target
  seen in C lies in A, and the lengths and zero offsets move where the true arm
  takes the shinai for the same servo angles;
* the detector's covariance of the target's centre (ArmTarget.covariance_A);
* the prediction's covariance of where a moving target will be (zero when it
  stands still; a tracker supplies it).

`hit_probability` draws those errors (Monte Carlo, seeded, vectorised over the
draws), moves the shinai along the plan through each draw's true kinematics and the
opponent by each draw's target error, and judges every draw as the rules do at the
shinai's first touch of the opponent (`hits.classify_strike` with
`hits_geometry.stopped_at_first_touch`): valid when only the valid part touches and
only the declared target (a tsuki within the tip tolerance of the tip), a foul when
it touches a non-target, the wrong part when the shaft lands, a miss when nothing is
touched along the swing. The shinai is spheres of its radius along its axis up to
one radius short of its flat tip and small spheres covering the tip (`shinai_spheres`:
a capsule's cap would reach a radius past it); the opponent is the model's parts
(spheres, cylinders and boxes, exact distances); the motion is the plan's, sampled at
`dt_s` from where the nominal
shinai first comes within reach of the errors to the end of the follow-through, and
each first touch placed between its samples. The rest of the arm is judged too
(probability_arm.py): a draw whose arm touches itself, our stand or (tsuba, hilt,
forearm) the opponent before its shinai's first touch is a foul (the wrong part for
the tsuba or hilt on a target), as the hit judge calls it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from scipy.spatial.transform import Rotation

from shunjun_drake import scene
from shunjun_drake.config import check, spec
from shunjun_drake.errors import ConfigError
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.probability_arm import ArmPairs
from shunjun_drake.planning.probability_kernels import (
    FOUL,
    MISS,
    VALID,
    WRONG_PART,
    first_touch_verdicts,
    nearest,
)
from shunjun_drake.rules import TARGET_KINDS, TECHNIQUE_TARGET, TSUKI_TIP_TOLERANCE_M

#: The calibration's parameter layout (calibration/model.py's PARAMETER_NAMES: planning
#: does not import calibration): rotation vector, translation, scales y and z, the three
#: lengths, the zero offsets of joints 1..4.
NUM_CALIBRATION_PARAMETERS = 15
_MAP = slice(0, 8)
_LENGTHS = slice(8, 11)
_OFFSETS = slice(11, 15)
#: Where the shinai's shaft begins along it, from the wrist axis (scene/arm.py) [m].
SHAFT_START_M = 0.06
#: Spheres around the rim in each ring at the shinai's tip, and the rings' spacing along
#: it in small spheres' radii (shinai_spheres).
RIM_SPHERES = 12
RIM_RING_STEP = 1.6
#: The window starts where the nominal shinai is within the errors' reach plus this [m].
WINDOW_MARGIN_M = 0.01
#: The rest of the arm's pairs are listed within the errors' reach plus this [m].
ARM_REACH_MARGIN_M = 0.002
#: Step of the finite differences of the camera map [rad, m, -].
_FD_STEP = 1e-6


@dataclass
class ProbabilityOptions:
    """How the hit probability is estimated."""
    # Monte Carlo draws per strike (the standard error is at most 0.5 / sqrt(samples)).
    samples: int = field(default=256, metadata=spec(16, 100000))
    # Time step along the swing [s].
    dt_s: float = field(default=0.002, metadata=spec(1e-4, 0.02, "s"))
    # Spacing of the points along the shinai's axis [m].
    point_spacing_m: float = field(default=0.008, metadata=spec(0.001, 0.05, "m"))
    # Seed of the draws (the same plan and uncertainty give the same probability).
    seed: int = field(default=0, metadata=spec(0, 2**31 - 1))

    def validate(self, source: str = "ProbabilityOptions") -> "ProbabilityOptions":
        return check(self, source, fix="Fix it in the probability options.")


@dataclass
class StrikeUncertainty:
    """The covariances of what a strike's plan does not know (SI units).

    ``calibration_x``: the calibration's 15 parameters (needed with a calibration
    covariance: the camera map's error moves a target by an amount that depends on
    the map); ``calibration_covariance`` (15, 15) in the same layout, or None.
    ``target_covariance_A``: the detector's covariance of the target's centre in A [m^2];
    ``prediction_covariance_A``: the prediction's, zero for a target standing still [m^2].
    ``bias_A``: a known mean error of the target's position (truth - belief) in A [m].
    """
    calibration_x: np.ndarray | None = None
    calibration_covariance: np.ndarray | None = None
    target_covariance_A: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    prediction_covariance_A: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    bias_A: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def validate(self) -> "StrikeUncertainty":
        """Raise ConfigError naming a covariance of the wrong shape, not finite, not
        symmetric or not positive semi-definite; return self."""
        n = NUM_CALIBRATION_PARAMETERS
        if (self.calibration_covariance is None) != (self.calibration_x is None):
            raise ConfigError("StrikeUncertainty: give calibration_x and "
                              "calibration_covariance together (or neither)")
        if self.calibration_x is not None:
            x = np.asarray(self.calibration_x, float)
            if x.shape != (n,) or not np.all(np.isfinite(x)):
                raise ConfigError(f"StrikeUncertainty.calibration_x must be {n} finite "
                                  f"parameters; got shape {x.shape}")
            _check_covariance("calibration_covariance", self.calibration_covariance, n)
        _check_covariance("target_covariance_A", self.target_covariance_A, 3)
        _check_covariance("prediction_covariance_A", self.prediction_covariance_A, 3)
        bias = np.asarray(self.bias_A, float)
        if bias.shape != (3,) or not np.all(np.isfinite(bias)):
            raise ConfigError(f"StrikeUncertainty.bias_A must be 3 finite numbers [m]; got "
                              f"{self.bias_A!r}")
        return self

    def scaled(self, factor: float) -> "StrikeUncertainty":
        """Every covariance times factor**2 (every standard deviation times factor)."""
        k = float(factor) ** 2
        return dataclasses.replace(
            self, calibration_covariance=(None if self.calibration_covariance is None
                                          else k * np.asarray(self.calibration_covariance)),
            target_covariance_A=k * np.asarray(self.target_covariance_A),
            prediction_covariance_A=k * np.asarray(self.prediction_covariance_A))


def _check_covariance(name: str, cov, n: int) -> None:
    c = np.asarray(cov, float)
    if c.shape != (n, n) or not np.all(np.isfinite(c)):
        raise ConfigError(f"StrikeUncertainty.{name} must be a finite {n}x{n} covariance; "
                          f"got shape {c.shape}")
    scale = max(float(np.abs(c).max()), 1e-300)
    if np.abs(c - c.T).max() > 1e-9 * scale:
        raise ConfigError(f"StrikeUncertainty.{name} is not symmetric")
    if np.linalg.eigvalsh(c).min() < -1e-9 * scale:
        raise ConfigError(f"StrikeUncertainty.{name} is not positive semi-definite "
                          f"(smallest eigenvalue {np.linalg.eigvalsh(c).min():.3g})")


@dataclass
class HitProbability:
    """The estimate: the fraction of draws judged each way, and how many draws."""
    valid: float
    foul: float
    wrong_part: float
    miss: float
    samples: int

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def covariance_sqrt(cov) -> np.ndarray:
    """A matrix L with L L^T = cov (for a semi-definite cov, from its eigenvectors)."""
    w, V = np.linalg.eigh(np.asarray(cov, float))
    return V * np.sqrt(np.clip(w, 0.0, None))


def map_jacobian(calibration_x, target_A) -> np.ndarray:
    """d p_A / d x[:8] (3, 8): how the camera map's parameters move the point p_A that the
    calibration puts a camera-frame point at (the camera's reading held fixed)."""
    x = np.asarray(calibration_x, float)
    p_C = _to_camera(x, np.asarray(target_A, float))
    J = np.empty((3, 8))
    for i in range(8):
        dx = np.zeros_like(x)
        dx[i] = _FD_STEP
        J[:, i] = (_to_arm(x + dx, p_C) - _to_arm(x - dx, p_C)) / (2 * _FD_STEP)
    return J


def _map(x):
    R = Rotation.from_rotvec(x[0:3]).as_matrix()
    return R, x[3:6], np.array([1.0, x[6], x[7]])


def _to_camera(x, p_A):
    R, t, s = _map(x)
    return s * (R @ p_A) + t


def _to_arm(x, p_C):
    R, t, s = _map(x)
    return R.T @ ((p_C - t) / s)


def sample_errors(uncertainty: StrikeUncertainty, target_A, n: int,
                  rng: np.random.Generator):
    """n draws of the truth's departure from the plan's belief: (target shift in A (n, 3)
    [m], length errors (n, 3) [m], zero-offset errors of the five joints (n, 5) [rad])."""
    shift = rng.standard_normal((n, 3)) @ covariance_sqrt(uncertainty.target_covariance_A).T
    shift += np.asarray(uncertainty.bias_A, float)
    shift += rng.standard_normal((n, 3)) @ covariance_sqrt(
        uncertainty.prediction_covariance_A).T
    d_len, d_off = np.zeros((n, 3)), np.zeros((n, 5))
    if uncertainty.calibration_covariance is not None:
        z = rng.standard_normal((n, NUM_CALIBRATION_PARAMETERS)) @ covariance_sqrt(
            uncertainty.calibration_covariance).T
        shift += z[:, _MAP] @ map_jacobian(uncertainty.calibration_x, target_A).T
        d_len, d_off[:, 1:] = z[:, _LENGTHS], z[:, _OFFSETS]
    return shift, d_len, d_off


@dataclass(frozen=True)
class _Solid:
    """One part of the opponent in A: kind (0 sphere, 1 cylinder, 2 box), centre, R_AP,
    size (sphere (r,), cylinder (r, half length), box half extents), role (0 the
    declared target, 1 another target, 2 an obstacle)."""
    kind: int
    centre_A: np.ndarray
    R_AP: np.ndarray
    size: tuple
    role: int


def opponent_solids(model, technique: str, target_A) -> list[_Solid]:
    """The opponent's collision parts in A, moved so that the declared target's centre is
    at target_A (where the plan aims); with no opponent in the model, the target alone."""
    kind = TECHNIQUE_TARGET[technique]
    target_A = np.asarray(target_A, float)
    if model.opponent is None:
        shape = model.shapes[kind]
        axis = model.target_axis_A(kind)
        R = (np.eye(3) if axis is None
             else RotationMatrix.MakeFromOneVector(np.asarray(axis, float), 2).matrix())
        if shape.kind == "sphere":
            return [_Solid(0, target_A, R, (shape.radius_m,), 0)]
        if shape.kind == "box":
            h = shape.radius_m
            return [_Solid(2, target_A, R, (h, h, shape.length_m / 2), 0)]
        return [_Solid(1, target_A, R, (shape.radius_m, shape.length_m / 2), 0)]
    X_AO = model.X_WA.inverse() @ model.opponent.X_WO()
    shift = target_A - model.target_centre_O_to_A(kind)
    out = []
    for part in scene.opponent_member(model.opponent.member).parts:
        if not part.collide:
            continue
        X_AP = X_AO @ RigidTransform(RollPitchYaw(part.rpy), part.xyz)
        role = 0 if part.name == kind else 1 if part.name in TARGET_KINDS else 2
        k = {"sphere": 0, "cylinder": 1, "box": 2}[part.kind]
        size = ((part.size[0],) if k == 0 else (part.size[0], part.size[1] / 2) if k == 1
                else tuple(0.5 * np.asarray(part.size, float)))
        out.append(_Solid(k, X_AP.translation() + shift, X_AP.rotation().matrix(), size, role))
    return out


def _arrays(solids: list[_Solid]):
    """The solids as the kernels take them: kinds, centres, frames, sizes (3 each), roles."""
    return (np.array([s.kind for s in solids]), np.array([s.centre_A for s in solids]),
            np.array([s.R_AP for s in solids]),
            np.array([(tuple(s.size) + (0.0, 0.0))[:3] for s in solids], float),
            np.array([s.role for s in solids]))


def _shinai_axis(q_true, lengths3, cross: bool = False):
    """The wrist's position and the shinai's direction in A, each (..., 3), at true angles
    q_true (..., 5) with lengths3 (..., 3) (the links' directions do not depend on their
    lengths, so the lengths may differ per draw); with `cross`, also the shinai frame's x
    and y axes (..., 3) each."""
    _, R = forward_kinematics(np.ascontiguousarray(np.broadcast_to(
        q_true, np.broadcast_shapes(np.shape(q_true), np.shape(lengths3)[:-1] + (5,)))),
        np.ones(3))
    lengths3 = np.asarray(lengths3, float)
    wrist = lengths3[..., 0, None] * R[..., 1, :, 2] + lengths3[..., 1, None] * R[..., 3, :, 2]
    if cross:
        return (wrist, R[..., 5, :, 2], np.ascontiguousarray(R[..., 5, :, 0]),
                np.ascontiguousarray(R[..., 5, :, 1]))
    return wrist, R[..., 5, :, 2]


def shinai_spheres(L4: float, radius: float, spacing: float):
    """The shinai from SHAFT_START_M to its flat tip as spheres: (along the axis from the
    wrist (P,) [m], offsets across it (P, 2) [m], radii (P,) [m]).

    Its axis carries spheres of its radius up to one radius short of the tip, so that
    none reaches past the tip (a capsule through the tip would reach one radius past it:
    a dō strike's tip would touch the body behind the dō first). Its last radius of
    length is covered by spheres of a third of its radius: at the tip's face one on the
    axis, a ring of 6 and a ring of 12 at the rim, and rings of 12 at the rim behind it;
    no point of the shinai's surface is more than 2.1 mm from them."""
    count = max(2, int(np.ceil((L4 - radius - SHAFT_START_M) / spacing)) + 1)
    along = list(np.linspace(SHAFT_START_M, L4 - radius, count))
    offsets = [(0.0, 0.0)] * count
    small = radius / 3.0
    rings = [(L4 - small, 0.0, 1, 0.0), (L4 - small, 0.5 * (radius - small), 6, 0.0),
             (L4 - small, radius - small, RIM_SPHERES, np.pi / RIM_SPHERES)]
    depth = L4 - small - RIM_RING_STEP * small
    while depth > L4 - radius:
        rings.append((depth, radius - small, RIM_SPHERES, 0.0))
        depth -= RIM_RING_STEP * small
    for a, ring, k, phase in rings:
        for angle in phase + np.arange(k) * (2 * np.pi / k):
            along.append(a)
            offsets.append((ring * np.cos(angle), ring * np.sin(angle)))
    radii = [radius] * count + [small] * (len(along) - count)
    return np.array(along), np.array(offsets), np.array(radii)


def _shinai_points(q_true, lengths3, along):
    """Points of the shinai's axis in A, (..., P, 3), at distances `along` (..., P) from
    the wrist axis."""
    wrist, direction = _shinai_axis(q_true, lengths3)
    return wrist[..., None, :] + np.asarray(along)[..., None] * direction[..., None, :]


def _window(model, q, solids, along, reach_m: float):
    """(k, active): the first sample k of `q` (the plan's true angles (T, 5) at the
    judged times) at which the nominal shinai comes within reach_m of the opponent (the
    shinai is judged from there to the end), and (T - k, S) which solids are within
    reach at each sample from k on."""
    pts = _shinai_points(q, model.robot.lengths3_m, along)
    active = nearest(pts, *_arrays(solids)[:4]) - model.robot.shinai_radius_m <= reach_m
    near = np.flatnonzero(active.any(axis=1))
    k = int(near[0]) if near.size else len(q) - 1
    return k, np.ascontiguousarray(active[k:])


def hit_probability(model, plan, uncertainty: StrikeUncertainty,
                    options: ProbabilityOptions | None = None) -> HitProbability:
    """P(valid hit) of `plan` (a StrikePlan made in `model`) under `uncertainty`: see the
    module docstring. Bad uncertainty or options raise ConfigError."""
    options = (options or ProbabilityOptions()).validate()
    uncertainty.validate()
    n = options.samples
    draws = sample_errors(uncertainty, plan.request.target_A, n,
                          np.random.default_rng(options.seed))
    share = np.bincount(judge_draws(model, plan, *draws, options), minlength=4) / n
    return HitProbability(float(share[VALID]), float(share[FOUL]), float(share[WRONG_PART]),
                          float(share[MISS]), n)


def judge_draws(model, plan, shift, d_len, d_off,
                options: ProbabilityOptions | None = None) -> np.ndarray:
    """The verdict (probability_kernels: VALID, FOUL, WRONG_PART, MISS) of `plan` in each
    of n truths: the opponent moved by shift (n, 3) [m] in A, the arm's lengths off by
    d_len (n, 3) [m] and its zero offsets by d_off (n, 5) [rad]."""
    options = options or ProbabilityOptions()
    robot = model.robot
    technique, target_A = plan.request.technique, np.asarray(plan.request.target_A, float)
    shift, d_len, d_off = (np.atleast_2d(np.asarray(a, float)) for a in (shift, d_len, d_off))
    L4 = float(robot.lengths3_m[2])
    count = max(2, int(np.ceil((L4 - SHAFT_START_M) / options.point_spacing_m)) + 1)
    along = np.linspace(SHAFT_START_M, L4, count)      # the axis, for the reach and window
    solids = opponent_solids(model, technique, target_A)
    # How far the errors can move the shinai relative to the opponent: the largest
    # draw's shift plus its tip's move at the strike posture.
    q_strike = plan.posture.q_servo + robot.offsets
    tip0 = _shinai_points(q_strike, robot.lengths3_m, along[-1:])[-1]
    tips = _shinai_points(q_strike + d_off, robot.lengths3_m + d_len,
                          (L4 + d_len[:, 2:3]))[:, -1]
    shift_reach = float(np.linalg.norm(shift, axis=-1).max(initial=0.0))
    reach = float(np.linalg.norm(tips - tip0, axis=-1).max(initial=0.0)
                  + shift_reach) + WINDOW_MARGIN_M
    # The judged times: from the start to the end of the follow-through (the middle of the
    # plan); the shinai from where it first comes within the errors' reach of the opponent.
    t = np.arange(0.0, 0.5 * plan.duration_s + 0.5 * options.dt_s, options.dt_s)
    q = plan.servo_angles_at(t) + robot.offsets      # (T, 5)
    k0, active = _window(model, q, solids, along, reach)
    # Each draw's shinai along the window (its wrist and direction, (n, T, 3)); its points
    # keep their place along it as a fraction of the draw's wrist-to-tip length.
    wrist, direction, cross_u, cross_v = _shinai_axis(
        q[k0:][None] + d_off[:, None], (robot.lengths3_m + d_len)[:, None], cross=True)
    s_along, s_offsets, s_radii = shinai_spheres(L4, robot.shinai_radius_m,
                                                 options.point_spacing_m)
    valid_point = s_along >= L4 - robot.valid_part_m
    if technique == "tsuki":
        valid_point &= s_along >= L4 - TSUKI_TIP_TOLERANCE_M
    verdicts, when = first_touch_verdicts(
        wrist, direction, cross_u, cross_v, s_along[None] * (L4 + d_len[:, 2:3]) / L4,
        s_offsets, s_radii, shift, valid_point, active, *_arrays(solids))
    # The rest of the arm: a touch of our stand, the arm itself or (tsuba, hilt, forearm)
    # the opponent before the shinai's first touch of the opponent decides the verdict.
    shift0 = (target_A - model.target_centre_O_to_A(TECHNIQUE_TARGET[technique])
              if model.opponent is not None else np.zeros(3))
    lever = float(robot.lengths3_m[:2].sum()) + SHAFT_START_M
    arm_reach = float((np.abs(d_off).sum(axis=1) * lever + np.abs(d_len).sum(axis=1))
                      .max(initial=0.0) + shift_reach + np.linalg.norm(shift0)
                      ) + ARM_REACH_MARGIN_M
    # (only up to the last draw's first touch: later samples cannot decide a verdict)
    last = min(len(q), int(np.ceil(when.max(initial=0.0))) + k0 + 1)
    arm = ArmPairs(model, q[:last], arm_reach, shift0)
    arm_when, arm_verdict = arm.first_touch(shift, d_len, d_off)
    first = (arm_verdict != MISS) & (arm_when <= when + k0)
    verdicts[first] = arm_verdict[first]
    return verdicts


def request_uncertainty(base: StrikeUncertainty, request) -> StrikeUncertainty:
    """`base` with the request's own target covariance (StrikeRequest.covariance_A), when it
    carries one."""
    cov = np.asarray(getattr(request, "covariance_A", []) or [], float)
    return base if cov.size == 0 else dataclasses.replace(base, target_covariance_A=cov)


def attach_probability(model, plan, uncertainty: StrikeUncertainty,
                       options: ProbabilityOptions | None = None) -> HitProbability:
    """Estimate `plan`'s hit probability and put it in its figures (``hit_probability``:
    the share of draws judged valid; ``hit_outcomes``: every verdict's share, and the
    draws), which the log's /planning/plan carries."""
    p = hit_probability(model, plan, uncertainty, options)
    plan.figures.update(hit_probability=p.valid, hit_outcomes=p.as_dict())
    return p
