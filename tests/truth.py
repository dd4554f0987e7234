"""Ground truth of the simulated scene, for tests and benchmarks (benchmarks/perception.py).

Where the opponent's targets really are, as the camera would measure them, and
how much of each the camera sees: what a perfect detector would report.
"""

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from shunjun_drake.camera.frames import Intrinsics, backproject
from shunjun_drake.rules import TARGET_KINDS
from shunjun_drake.scene.family import opponent_member


def opponent_truth_C(scenario, X_WC: RigidTransform) -> dict[str, np.ndarray]:
    """True centres of the opponent's targets as the camera measures them.

    diag(scale) * p_C: the design's camera model (measured = S * true), so a
    perfect detector reports these; X_WC is the camera's true pose.
    """
    X_CO = X_WC.inverse() @ scenario.opponent.X_WO()
    scale = np.asarray(scenario.camera_pose.scale, float)
    centres = opponent_member(scenario.opponent.member).target_centres_O()
    return {k: scale * (X_CO @ v) for k, v in centres.items()}


def visible_target_pixels(depth_true: np.ndarray, valid: np.ndarray, intr: Intrinsics, scenario,
                          X_WC: RigidTransform, tolerance_m: float = 0.004) -> dict[str, int]:
    """Valid pixels whose true surface point lies on each target's surface (visibility),
    for the scenario's opponent family member."""
    z = np.where(np.isfinite(depth_true) & (depth_true > 0), depth_true, np.nan)
    P_C = backproject(z, intr).reshape(-1, 3)
    ok = valid.reshape(-1) & np.isfinite(P_C[:, 2])
    X_OC = scenario.opponent.X_WO().inverse() @ X_WC
    P_O = (X_OC.rotation().matrix() @ P_C[ok].T).T + X_OC.translation()
    counts = {}
    for part in opponent_member(scenario.opponent.member).parts:
        if part.name not in TARGET_KINDS:
            continue
        X_OP = RigidTransform(RollPitchYaw(part.rpy), part.xyz)
        Q = (X_OP.inverse().rotation().matrix() @ P_O.T).T + X_OP.inverse().translation()
        if part.kind == "sphere":
            on = np.abs(np.linalg.norm(Q, axis=1) - part.size[0]) <= tolerance_m
        elif part.kind == "box":
            q = np.abs(Q) - np.asarray(part.size) / 2
            on = np.all(q <= tolerance_m, axis=1) & np.any(q >= -tolerance_m, axis=1)
        else:
            r, length = part.size
            rho = np.linalg.norm(Q[:, :2], axis=1)
            on = (rho <= r + tolerance_m) & (np.abs(Q[:, 2]) <= length / 2 + tolerance_m) & (
                (rho >= r - tolerance_m) | (np.abs(Q[:, 2]) >= length / 2 - tolerance_m))
        counts[part.name] = int(on.sum())
    return counts
