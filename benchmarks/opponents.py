"""Opponent-family benchmark, detection: any opponent's targets found and located, no look-alike taken.

Over ``--members`` members of the opponent family (scene/family.py; members 1..N,
each with targets of its own shapes and sizes, guard, colours, light and decoys)
x ``--placements`` random placements each (distance and sideways +-5 cm, turn
+-15 deg about the rules' 50 cm), it renders the opponent with the SimCamera
(Drake VTK + the ToF noise model, the member's light) with our arm raised out of
view, and runs the default ``detect_targets`` (no configuration: the family's
documented ranges are the defaults').

Figures (truth and visibility from tests/truth.py, the member's geometry):

* ``detected_rate``: visible targets found (a detection of the right kind within
  ``MATCH_RADIUS_M`` of the true centre) over the visible ones; a target is
  visible with at least ``--min-visible`` valid pixels on its surface;
* ``centre_error_mm_median`` / ``_p95`` of the found ones (also per kind and per
  shape); the centre of a curved-plate do is its centre of curvature;
* ``false_targets``: detections that match no target (decoys present on
  ``frames_with_decoys`` frames);
* ``detect_median_ms``: the median over frames of each frame's median of
  ``--repeats`` calls, timed after a warm-up in a fresh interpreter (as
  benchmarks/perception.py does, for the same reason: numpy runs slower in the
  process that rendered).

    .venv/bin/python benchmarks/opponents.py [--members 50] [--placements 2] [--seed 0]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pydrake.systems.analysis import Simulator  # noqa: E402

from shunjun_drake.camera.config import SimCamera  # noqa: E402
from shunjun_drake.camera.frames import depth_intrinsics  # noqa: E402
from shunjun_drake.camera.sources import ideal_depth  # noqa: E402
from shunjun_drake.perception import DetectorConfig, detect_targets  # noqa: E402
from shunjun_drake.rules import TARGET_KINDS  # noqa: E402
from shunjun_drake.scene.family import opponent_member  # noqa: E402
from shunjun_drake.scene.opponent import OpponentPlacement  # noqa: E402
from shunjun_drake.station.camera import make_camera_scene  # noqa: E402
from shunjun_drake.station.scenario import Scenario  # noqa: E402
from tests.truth import opponent_truth_C, visible_target_pixels  # noqa: E402

#: The arm raised out of the camera's view (servo angles [rad]).
RAISED_RAD = [-2.4, 0.0, 0.6, 0.0, 0.0]
MATCH_RADIUS_M = 0.06


def placements(members, per_member: int, rng) -> list[OpponentPlacement]:
    """Random placements (+-5 cm along and across, +-15 deg) for each member."""
    return [OpponentPlacement(distance_m=0.5 + float(rng.uniform(-0.05, 0.05)),
                              lateral_m=float(rng.uniform(-0.05, 0.05)),
                              yaw_deg=float(rng.uniform(-15, 15)), member=int(m))
            for m in members for _ in range(per_member)]


def render(poses, seed: int, min_visible: int) -> dict:
    """Rendered frames with their truth: clouds, truth centres (n, 3, 3), visibility."""
    cam = SimCamera()
    intr = depth_intrinsics(cam)
    clouds, truth, pix = [], [], []
    for i, pose in enumerate(poses):
        sc = Scenario(camera=cam, opponent=pose, random_seed=seed + i)
        diagram, camera = make_camera_scene(sc, position_rad=RAISED_RAD)
        ctx = diagram.CreateDefaultContext()
        Simulator(diagram, ctx).Initialize()
        frame = diagram.GetOutputPort("camera_frame").Eval(ctx)
        X_WC = diagram.GetOutputPort("X_WC").Eval(ctx)
        cloud = np.ascontiguousarray(frame.point_cloud_C)
        t = opponent_truth_C(sc, X_WC)
        p = visible_target_pixels(ideal_depth(diagram, camera, ctx),
                                  np.isfinite(cloud[..., 2]), intr, sc, X_WC)
        clouds.append(cloud)
        truth.append([t[k] for k in TARGET_KINDS])
        pix.append([p[k] for k in TARGET_KINDS])
    return {"clouds": np.stack(clouds), "truth": np.array(truth), "pix": np.array(pix),
            "visible": np.array(pix) >= min_visible,
            "poses": np.array([[p.distance_m, p.lateral_m, p.yaw_deg, p.member] for p in poses])}


def match(targets, truth: np.ndarray, visible: np.ndarray):
    """(error [m] per found visible kind, missed kinds, false detections)."""
    errors, used = {}, set()
    for j, kind in enumerate(TARGET_KINDS):
        if not visible[j]:
            continue
        cands = [(float(np.linalg.norm(t.position_C - truth[j])), i)
                 for i, t in enumerate(targets) if t.kind == kind and i not in used]
        cands = [c for c in cands if c[0] <= MATCH_RADIUS_M]
        if cands:
            e, i = min(cands)
            errors[kind] = e
            used.add(i)
    missed = [k for j, k in enumerate(TARGET_KINDS) if visible[j] and k not in errors]
    false = []
    for i, t in enumerate(targets):
        if i in used:
            continue
        j = TARGET_KINDS.index(t.kind) if t.kind in TARGET_KINDS else None
        # a found target too hidden to count as visible is neither a hit nor a false one
        if j is not None and np.linalg.norm(t.position_C - truth[j]) <= MATCH_RADIUS_M:
            continue
        false.append(t.kind)
    return errors, missed, false


def evaluate(frames: dict, repeats: int, verbose: bool) -> dict:
    clouds, truth, visible, poses = (frames["clouds"], frames["truth"], frames["visible"],
                                     frames["poses"])
    cfg = DetectorConfig()  # the defaults: no configuration for any member
    t0 = time.perf_counter()
    detect_targets(clouds[0], cfg)
    warmup_ms = 1e3 * (time.perf_counter() - t0)
    ms, errs, missed, false = [], [], [], []
    by_kind = {k: [] for k in TARGET_KINDS}
    by_shape: dict[str, list] = {}
    missed_shape: dict[str, int] = {}
    decoy_frames = 0
    for i, cloud in enumerate(clouds):
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            targets = detect_targets(cloud, cfg)
            ts.append(time.perf_counter() - t)
        ms.append(1e3 * float(np.median(ts)))
        spec = opponent_member(int(poses[i, 3]))
        decoy_frames += bool(spec.decoys)
        e, m, f = match(targets, truth[i], visible[i])
        for k, v in e.items():
            errs.append(1e3 * v)
            by_kind[k].append(1e3 * v)
            by_shape.setdefault(f"{k}_{spec.target(k).shape}", []).append(1e3 * v)
        for k in m:
            key = f"{k}_{spec.target(k).shape}"
            missed_shape[key] = missed_shape.get(key, 0) + 1
        missed += m
        false += f
        if verbose or m or f:
            print(f"frame {i:3d} member {int(poses[i, 3]):3d} d={poses[i, 0]:.3f} "
                  f"lat={poses[i, 1]:+.3f} yaw={poses[i, 2]:+5.1f} px {frames['pix'][i].tolist()} "
                  f"shapes {[spec.target(k).shape for k in TARGET_KINDS]} "
                  f"errors_mm { {k: round(1e3 * v, 1) for k, v in e.items()} } "
                  f"missed {m} false {f} decoys {list(spec.decoys)} {ms[-1]:.2f} ms", flush=True)

    def q(v, p):
        return round(float(np.percentile(v, p)), 2) if v else None

    n_visible = int(visible.sum())
    return {
        "benchmark": "opponents", "part": "detection", "frames": len(clouds),
        "members": len(set(poses[:, 3].astype(int).tolist())),
        "visible_targets": n_visible, "detected": n_visible - len(missed),
        "detected_rate": round((n_visible - len(missed)) / max(n_visible, 1), 4),
        "centre_error_mm_median": q(errs, 50), "centre_error_mm_p95": q(errs, 95),
        "centre_error_mm_by_kind": {k: {"median": q(v, 50), "p95": q(v, 95), "n": len(v)}
                                    for k, v in by_kind.items()},
        "centre_error_mm_by_shape": {k: {"median": q(v, 50), "p95": q(v, 95), "n": len(v)}
                                     for k, v in sorted(by_shape.items())},
        "missed_by_shape": missed_shape,
        "false_targets": len(false), "frames_with_decoys": decoy_frames,
        "detect_median_ms": round(float(np.median(ms)), 3), "warmed_up": True,
        "warmup_first_call_ms": round(warmup_ms, 1),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=50, help="members 1..N of the family")
    ap.add_argument("--placements", type=int, default=2, help="random placements per member")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--min-visible", type=int, default=40,
                    help="valid pixels on a target's surface for it to count as visible")
    ap.add_argument("--save", help="also keep the rendered frames in this .npz")
    ap.add_argument("--frames", help="evaluate these saved frames (no rendering)")
    ap.add_argument("--verbose", action="store_true", help="a line per frame")
    args = ap.parse_args(argv)
    if args.frames:
        with np.load(args.frames) as z:
            frames = {k: z[k] for k in z.files}
        print(json.dumps(evaluate(frames, args.repeats, args.verbose)))
        return 0
    rng = np.random.default_rng(args.seed)
    poses = placements(range(1, args.members + 1), args.placements, rng)
    frames = render(poses, args.seed, args.min_visible)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.save or os.path.join(tmp, "frames.npz")
        np.savez(path, **frames)
        # Time in a fresh interpreter that never rendered (see the module docstring).
        return subprocess.run([sys.executable, os.path.abspath(__file__), "--frames", path,
                               "--repeats", str(args.repeats)]
                              + (["--verbose"] if args.verbose else [])).returncode


if __name__ == "__main__":
    sys.exit(main())
