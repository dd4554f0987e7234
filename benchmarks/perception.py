"""Perception benchmark: detection time and accuracy on sim-camera frames of random opponent poses.

Renders the opponent with the SimCamera (Drake VTK + the ToF noise model) at
random poses (distance, lateral offset, yaw; every target centre 0.3-0.8 m
from the camera and inside the image), with two look-alike distractors (a red
cube and a blue ball: target colours, wrong shapes). On each frame it times

* ours: ``detect_targets`` (crop, region growing, HSV, shape fits; numba kernels);
* the peer: Open3D ``cluster_dbscan`` on the cropped points, then the same
  HSV >= 60 % rule, position = centroid (eps chosen to find every target);
* a kd-tree region growing (scipy cKDTree pairs within the distance
  threshold joined when similar in colour, then the same classification).

Accuracy: centre error against the simulation's true centres transformed
into C (and scaled by the camera's scale error, which is what a perfect
camera-frame measurement reads). A target counts as visible with at least
``--min-visible`` valid pixels on its surface; a detection matches a visible
target of its kind within 60 mm (the seed's centroid sits ~35 mm in front of
the centre), and every other detection is a false target. The arm is raised
out of view (in the chudan posture it hides most of the kote).

Timing: the frames are rendered in this process, then timed in a fresh
interpreter (``--in-process`` to time here): after Drake's VTK (Mesa
llvmpipe) rendering, numpy code in the same process ran ~1.5x slower in our
runs (large temporaries; ``mallopt(M_MMAP_THRESHOLD, 64 MB)`` removed most of
it), which would penalise every pipeline. Per frame the pipelines run in
turn, ``--repeats`` times each, and the median is kept; the figures are the
medians over frames. Open3D runs with its default threads and
``OMP_WAIT_POLICY=PASSIVE``.

Warm-up: our kernels are numba-compiled on the first call of a process (or
loaded from ``__pycache__`` when cached), so before any timing every pipeline
runs once on the first frame; that first call's time is reported apart
(``warmup_first_call_ms``, compile or cache load included) and is not in the
medians (``"warmed_up": true``).

    .venv/bin/python benchmarks/perception.py [--poses 20] [--repeats 5] [--seed 0]
"""

import argparse
import json
import logging
import os
import sys

# Open3D's OpenMP workers otherwise spin after each call and take the core
# the next measurement runs on; passive waiting keeps the interleaved timings fair.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pydrake.systems.analysis import Simulator  # noqa: E402
from scipy.sparse import csr_matrix  # noqa: E402
from scipy.sparse.csgraph import connected_components  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from shunjun_drake.camera.config import Distractor, SimCamera  # noqa: E402
from shunjun_drake.camera.frames import depth_intrinsics  # noqa: E402
from shunjun_drake.camera.sources import ideal_depth  # noqa: E402
from shunjun_drake.perception import (  # noqa: E402
    DetectorConfig,
    crop_mask,
    detect_targets,
    in_hsv_range,
    rgb_to_hsv,
)
from shunjun_drake.robot import resolve_robot  # noqa: E402
from shunjun_drake.scene.opponent import OpponentPlacement  # noqa: E402
from shunjun_drake.scene.placement import X_WA, CameraPose  # noqa: E402
from shunjun_drake.station.camera import make_camera_scene  # noqa: E402
from shunjun_drake.station.scenario import Scenario  # noqa: E402
from tests.truth import opponent_truth_C, visible_target_pixels  # noqa: E402

log = logging.getLogger("benchmarks.perception")

#: The arm raised out of the camera's view (servo angles [rad]); chudan hides the kote.
RAISED_RAD = [-2.4, 0.0, 0.6, 0.0, 0.0]
KINDS = ("men", "kote", "do")
MATCH_RADIUS_M = 0.06  # the seed's centroid sits ~35 mm in front of the centre


def distractors() -> list[Distractor]:
    return [Distractor(name="red_cube", kind="box", size=[0.06, 0.06, 0.06], frame="O",
                       xyz_m=[0.03, -0.24, 0.36], rpy_deg=[0, 0, 30],
                       rgba=[0.85, 0.08, 0.08, 1.0]),
            Distractor(name="blue_ball", kind="sphere", size=[0.035], frame="O",
                       xyz_m=[0.05, -0.2, 0.24], rgba=[0.08, 0.22, 0.85, 1.0])]


def random_poses(n: int, rng: np.random.Generator, intr) -> list[OpponentPlacement]:
    """Opponent placements whose targets are 0.3-0.8 m from the camera and in view."""
    X_WC = X_WA @ CameraPose().X_AC()
    out = []
    while len(out) < n:
        p = OpponentPlacement(distance_m=float(rng.uniform(0.2, 0.75)),
                              lateral_m=float(rng.uniform(-0.02, 0.2)),
                              yaw_deg=float(rng.uniform(-30, 30)))
        sc = Scenario(opponent=p)
        ok = True
        for c in opponent_truth_C(sc, X_WC).values():
            u = intr.fx * c[0] / c[2] + intr.cx
            v = intr.fy * c[1] / c[2] + intr.cy
            ok &= 0.3 <= np.linalg.norm(c) <= 0.8 and 25 <= u <= intr.width - 25 and (
                15 <= v <= intr.height - 15)
        if ok:
            out.append(p)
    return out


# --------------------------------------------------------------------------
def classify_clusters(pts: np.ndarray, labels: np.ndarray, cfg: DetectorConfig, min_size: int):
    """The seed's rule on clusters: kind if >= 60 % in its HSV range; centroid position."""
    out = []
    if len(labels) == 0 or labels.max() < 0:
        return out
    n = labels.max() + 1
    keep = labels >= 0
    lab, P = labels[keep], pts[keep]
    counts = np.bincount(lab, minlength=n)
    hsv = rgb_to_hsv(P[:, 3:])
    for k in cfg.kinds:
        frac = np.bincount(lab, in_hsv_range(hsv, cfg.kind_config[k]), n) / np.maximum(counts, 1)
        for c in np.flatnonzero((frac >= cfg.min_color_fraction) & (counts >= min_size)):
            out.append((k, P[lab == c, :3].mean(axis=0)))
    return out


def open3d_pipeline(cloud: np.ndarray, cfg: DetectorConfig, eps: float, min_points: int):
    import open3d as o3d
    mask = crop_mask(cloud, cfg)
    pts = cloud[mask]
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[:, :3].astype(np.float64)))
    labels = np.asarray(pc.cluster_dbscan(eps=eps, min_points=min_points, print_progress=False))
    return classify_clusters(pts, labels, cfg, cfg.kind_config["kote"].min_points)


def kdtree_pipeline(cloud: np.ndarray, cfg: DetectorConfig):
    mask = crop_mask(cloud, cfg)
    pts = cloud[mask]
    tree = cKDTree(pts[:, :3])
    pairs = tree.query_pairs(cfg.distance_threshold_m, output_type="ndarray")
    dc = pts[pairs[:, 0], 3:] - pts[pairs[:, 1], 3:]
    ok = np.einsum("nk,nk->n", dc, dc) <= cfg.point_color_threshold ** 2
    pairs = pairs[ok]
    n, labels = connected_components(csr_matrix(
        (np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), shape=(len(pts),) * 2),
        directed=False)
    counts = np.bincount(labels, minlength=n)
    labels = np.where(counts[labels] >= cfg.min_cluster_size, labels, -1)
    return classify_clusters(pts, labels, cfg, cfg.kind_config["kote"].min_points)


def match(found: list[tuple[str, np.ndarray]], truth: dict, visible: dict):
    """(errors per kind [m], missed, false) of detections against the visible truth."""
    errors, used = {}, set()
    for kind in KINDS:
        if not visible[kind]:
            continue
        cands = [(np.linalg.norm(p - truth[kind]), i) for i, (k, p) in enumerate(found)
                 if k == kind and i not in used]
        cands = [c for c in cands if c[0] <= MATCH_RADIUS_M]
        if cands:
            e, i = min(cands)
            errors[kind] = e
            used.add(i)
    missed = sum(1 for k in KINDS if visible[k] and k not in errors)
    false = sum(1 for i, (k, p) in enumerate(found) if i not in used and not (
        k in truth and not visible.get(k, True) and np.linalg.norm(p - truth[k]) <= MATCH_RADIUS_M))
    return errors, missed, false


def _posture(args) -> list[float]:
    from shunjun_drake.robot import CHUDAN_RAD
    return list(CHUDAN_RAD) if args.posture == "chudan" else RAISED_RAD


def _render_frames(poses, cam_cfg, args, intr):
    """Render each pose; (pose, scenario, cloud, truth, visible, visible pixels) per frame."""
    frames = []
    for i, pose in enumerate(poses):
        sc = Scenario(camera=cam_cfg, opponent=pose, random_seed=args.seed + i)
        diagram, camera = make_camera_scene(sc, position_rad=_posture(args))
        ctx = diagram.CreateDefaultContext()
        Simulator(diagram, ctx).Initialize()
        frame = diagram.GetOutputPort("camera_frame").Eval(ctx)
        X_WC = diagram.GetOutputPort("X_WC").Eval(ctx)
        cloud = frame.point_cloud_C
        truth = opponent_truth_C(sc, X_WC)
        pix = visible_target_pixels(ideal_depth(diagram, camera, ctx),
                                    np.isfinite(cloud[..., 2]), intr, sc, X_WC)
        visible = {k: pix[k] >= args.min_visible for k in KINDS}
        frames.append((pose, sc, cloud, truth, visible, pix))
    return frames


def _save_frames(path, frames) -> None:
    np.savez(path, clouds=np.stack([f[2] for f in frames]),
             truth=np.array([[f[3][k] for k in KINDS] for f in frames]),
             pix=np.array([[f[5][k] for k in KINDS] for f in frames]),
             visible=np.array([[f[4][k] for k in KINDS] for f in frames]),
             poses=np.array([[f[0].distance_m, f[0].lateral_m, f[0].yaw_deg] for f in frames]))


def _load_frames(path):
    z = np.load(path)
    out = []
    for cloud, truth, pix, vis, p in zip(z["clouds"], z["truth"], z["pix"], z["visible"],
                                         z["poses"]):
        pose = OpponentPlacement(distance_m=float(p[0]), lateral_m=float(p[1]),
                                 yaw_deg=float(p[2]))
        out.append((pose, Scenario(opponent=pose), np.ascontiguousarray(cloud),
                    dict(zip(KINDS, truth)), dict(zip(KINDS, map(bool, vis))),
                    dict(zip(KINDS, map(int, pix)))))
    return out


def timed(fn, repeats: int):
    ts = []
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return out, float(np.median(ts))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eps", type=float, default=0.008,
                    help="Open3D DBSCAN eps [m]; 8 mm finds every target, 12 mm and more join "
                         "the kote to the forearm and the men to the neck")
    ap.add_argument("--min-visible", type=int, default=40,
                    help="valid pixels on a target's surface for it to count as visible")
    ap.add_argument("--no-open3d", action="store_true")
    ap.add_argument("--posture", choices=["raised", "chudan"], default="raised",
                    help="our arm: raised out of view, or in the chudan guard in front of the "
                         "camera (self-removal at work; it hides parts of the targets)")
    ap.add_argument("--in-process", action="store_true",
                    help="time in the process that rendered (slower: see the module docstring)")
    ap.add_argument("--frames", help=argparse.SUPPRESS)  # internal: time these saved frames
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    rng = np.random.default_rng(args.seed)
    cam_cfg = SimCamera(distractors=distractors())
    intr = depth_intrinsics(cam_cfg)
    poses = random_poses(args.poses, rng, intr)
    cfg = DetectorConfig()
    have_o3d = not args.no_open3d
    if have_o3d:
        try:
            import open3d  # noqa: F401
        except Exception as e:  # noqa: BLE001
            print(f"open3d unavailable ({e}); the peer is skipped", file=sys.stderr)
            have_o3d = False
    ours_ms, o3d_ms, kd_ms = [], [], []
    errs = {k: [] for k in KINDS}
    peer_errs = {k: [] for k in KINDS}
    tot = {"missed": 0, "false": 0, "visible": 0, "o3d_missed": 0, "o3d_false": 0,
           "kd_missed": 0, "kd_false": 0}
    robot = resolve_robot("seed_measured")
    if args.frames:
        frames = _load_frames(args.frames)
        tot["visible"] = sum(sum(f[4].values()) for f in frames)
    else:
        frames = _render_frames(poses, cam_cfg, args, intr)
        tot["visible"] = sum(sum(f[4].values()) for f in frames)
        if not args.in_process:
            # Time in a fresh interpreter that never rendered: after Drake's VTK
            # (Mesa llvmpipe) rendering, numpy's large temporaries come back slower
            # in this process (malloc behaviour), which would penalise every pipeline.
            import subprocess
            import tempfile
            with tempfile.TemporaryDirectory() as tmp:
                path = os.path.join(tmp, "frames.npz")
                _save_frames(path, frames)
                rest = [a for a in (argv if argv is not None else sys.argv[1:])]
                return subprocess.run([sys.executable, os.path.abspath(__file__), *rest,
                                       "--frames", path]).returncode
    # Phase 2: per frame, the three pipelines in turn (interleaved, so a change in
    # the machine's load hits them alike).
    lines = []
    # Warm-up (numba compiles or loads its cache on the first call): not timed.
    t0 = time.perf_counter()
    detect_targets(frames[0][2], cfg, robot=robot, q=_posture(args),
                   X_AC=frames[0][1].camera_pose.X_AC())
    warmup_ms = 1e3 * (time.perf_counter() - t0)
    kdtree_pipeline(frames[0][2], cfg)
    if have_o3d:
        open3d_pipeline(frames[0][2], cfg, args.eps, 10)
    for i, (pose, sc, cloud, truth, visible, pix) in enumerate(frames):
        X_AC = sc.camera_pose.X_AC()
        targets, t_ours = timed(lambda cloud=cloud, X_AC=X_AC: detect_targets(
            cloud, cfg, robot=robot, q=_posture(args), X_AC=X_AC), args.repeats)
        ours_ms.append(1e3 * t_ours)
        found = [(t.kind, t.position_C) for t in targets]
        e, m, f = match(found, truth, visible)
        for k, v in e.items():
            errs[k].append(1e3 * v)
        tot["missed"] += m
        tot["false"] += f
        line = (f"pose {i:2d}: d={pose.distance_m:.2f} lat={pose.lateral_m:+.2f} "
                f"yaw={pose.yaw_deg:+5.1f}  visible px {pix}  ours {1e3 * t_ours:5.2f} ms "
                + str([(t.kind, round(1e3 * float(np.linalg.norm(t.position_C
                                                                  - truth[t.kind])), 1))
                       if t.kind in truth else t.kind for t in targets]))
        kd, t_kd = timed(lambda cloud=cloud: kdtree_pipeline(cloud, cfg), args.repeats)
        kd_ms.append(1e3 * t_kd)
        _, m, f = match(kd, truth, visible)
        tot["kd_missed"] += m
        tot["kd_false"] += f
        line += f"  kdtree {1e3 * t_kd:6.2f} ms"
        if have_o3d:
            peer, t_o3d = timed(lambda cloud=cloud: open3d_pipeline(cloud, cfg, args.eps, 10),
                                args.repeats)
            o3d_ms.append(1e3 * t_o3d)
            e, m, f = match(peer, truth, visible)
            for k, v in e.items():
                peer_errs[k].append(1e3 * v)
            tot["o3d_missed"] += m
            tot["o3d_false"] += f
            line += f"  open3d {1e3 * t_o3d:6.2f} ms"
        lines.append(line)
    print("\n".join(lines), flush=True)

    def stats(v):
        return {"median": round(float(np.median(v)), 2) if v else None,
                "max": round(float(np.max(v)), 2) if v else None, "n": len(v)}

    detect = float(np.median(ours_ms))
    result = {
        "benchmark": "perception", "frames": len(poses), "image": [intr.width, intr.height],
        "detect_median_ms": round(detect, 3), "warmed_up": True,
        "warmup_first_call_ms": round(warmup_ms, 1),
        "open3d_median_ms": round(float(np.median(o3d_ms)), 3) if o3d_ms else None,
        "speedup_vs_open3d": round(float(np.median(o3d_ms)) / detect, 2) if o3d_ms else None,
        "kdtree_median_ms": round(float(np.median(kd_ms)), 3),
        "speedup_vs_kdtree": round(float(np.median(kd_ms)) / detect, 2),
        "centre_error_mm": {k: stats(v) for k, v in errs.items()},
        "visible_targets": tot["visible"], "missed": tot["missed"],
        "false_targets": tot["false"],
        "open3d_centroid_error_mm": {k: stats(v) for k, v in peer_errs.items()} if o3d_ms
        else None,
        "open3d_missed": tot["o3d_missed"] if o3d_ms else None,
        "open3d_false_targets": tot["o3d_false"] if o3d_ms else None,
        "kdtree_missed": tot["kd_missed"], "kdtree_false_targets": tot["kd_false"],
        "open3d_eps_m": args.eps, "seed": args.seed, "posture": args.posture,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
