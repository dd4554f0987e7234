"""The compiled kernels against the numpy/scipy steps they replaced (exact labels).

``grid_grow_regions`` is the previous region growing (whole-grid array tests,
ndimage.label of interior pixels, csgraph for boundary pixels, bincount
merges), kept here as the oracle: the kernel must give the same labels, in
the same numbering, with the region-colour merge and the size limits on.
"""

import numpy as np
import pytest
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.perception.config import DetectorConfig
from shunjun_drake.perception.segmentation import (
    _crop_points,
    class_lut,
    crop_classify,
    grow_regions,
    robot_capsules_C,
    self_mask,
)
from shunjun_drake.robot import resolve_robot
from shunjun_drake.scene.placement import seed_X_AC

#: Pixel offsets of the 4 "forward" neighbours that make 8-connectivity.
_NEIGHBOURS = ((0, 1), (1, 0), (1, 1), (1, -1))
#: 8-connectivity for scipy.ndimage.label.
_EIGHT = np.ones((3, 3), bool)


def _components(n: int, src: np.ndarray, dst: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of an undirected graph on n nodes given by its edges.

    Builds the CSR arrays directly (sorted by source) so scipy skips its
    COO conversion; the labels are scipy.sparse.csgraph's.
    """
    if len(src) == 0:
        return n, np.arange(n)
    order = np.argsort(src, kind="stable")
    indices = dst[order].astype(np.int32)
    indptr = np.zeros(n + 1, np.int32)
    np.cumsum(np.bincount(src, minlength=n), out=indptr[1:])
    graph = csr_matrix((np.ones(len(indices)), indices, indptr), shape=(n, n))
    return connected_components(graph, directed=False)



def grid_grow_regions(pixels: np.ndarray, pts: np.ndarray, cls: np.ndarray | None, width: int,
                 cfg: DetectorConfig) -> tuple[np.ndarray, int]:
    """Region labels (N,) in [0, n) or -1, and n, of points (N, 6) at flat pixels (N,).

    The criteria of region_grow, computed exactly with C loops: the points
    go onto a dense grid over their bounding box; per neighbour direction,
    whole-grid array tests give the joined pairs (near, similar colour, same
    class) and the cut ones (both present, not joined). A pixel with no cut
    pair is *interior*: any two adjacent interior pixels are joined, so
    ``scipy.ndimage.label`` of the interior pixels (8-connected) gives the
    components among them; the few *boundary* pixels then join those
    components through their own joined pairs (a small graph for
    scipy.sparse.csgraph). Region-colour merge and the size limits work on
    per-region sums (bincount).
    """
    n_pts = len(pixels)
    if n_pts == 0:
        return np.zeros(0, np.intp), 0
    row, col = np.divmod(pixels, width)
    r0, c0 = int(row.min()), int(col.min())
    bh, bw = int(row.max()) - r0 + 3, int(col.max()) - c0 + 3  # one spare pixel around
    rr, cc = row - r0 + 1, col - c0 + 1
    grid = np.zeros((6, bh, bw), np.float32)
    grid[:, rr, cc] = pts.T
    np.nan_to_num(grid[3:], copy=False)
    key = np.zeros((bh, bw), np.int16)  # 0: no point; else the class + 2
    key[rr, cc] = 2 if cls is None else cls.astype(np.int16) + 2
    d_thr2 = np.float32(cfg.distance_threshold_m ** 2)
    c_thr2 = np.float32(cfg.point_color_threshold ** 2)
    inner = (slice(1, bh - 1), slice(1, bw - 1))
    ka = key[inner]
    present = ka > 0
    bad = np.zeros((bh, bw), bool)
    joins, crosses = [], []
    for dr, dc in _NEIGHBOURS:
        other = (slice(1 + dr, bh - 1 + dr), slice(1 + dc, bw - 1 + dc))
        kb = key[other]
        both = present & (kb > 0)
        d = grid[(slice(None),) + inner] - grid[(slice(None),) + other]
        d *= d
        with np.errstate(invalid="ignore"):
            near = both & (ka == kb) & ((d[0] + d[1] + d[2]) <= d_thr2)
        join = near & ((d[3] + d[4] + d[5]) <= c_thr2)
        cut = both & ~join
        bad[inner] |= cut
        bad[other] |= cut
        joins.append(join)
        crosses.append(near & ~join)
    interior = (key > 0) & ~bad
    node, n_int = ndimage.label(interior, _EIGHT)
    node -= 1  # interior components 0..n_int-1; -1 elsewhere
    boundary = np.flatnonzero(bad)
    if len(boundary):
        node.flat[boundary] = n_int + np.arange(len(boundary))
        src, dst = [], []
        for (dr, dc), join in zip(_NEIGHBOURS, joins):
            other = (slice(1 + dr, bh - 1 + dr), slice(1 + dc, bw - 1 + dc))
            e = join & (bad[inner] | bad[other])
            src.append(node[inner][e])
            dst.append(node[other][e])
        n1, comp = _components(n_int + len(boundary), np.concatenate(src),
                               np.concatenate(dst))
        lab = comp[node[rr, cc]]
    else:
        n1, lab = n_int, node[rr, cc]
    counts = np.bincount(lab, minlength=n1)
    # Merge adjacent regions of similar mean colour.
    la = np.concatenate([node[inner][x] for x in crosses])
    if len(la):
        lb = np.concatenate([node[(slice(1 + dr, bh - 1 + dr), slice(1 + dc, bw - 1 + dc))][x]
                             for (dr, dc), x in zip(_NEIGHBOURS, crosses)])
        if len(boundary):
            la, lb = comp[la], comp[lb]
        diff = la != lb
        la, lb = la[diff], lb[diff]
        if len(la):
            rgb = np.nan_to_num(pts[:, 3:])
            mean_rgb = np.stack([np.bincount(lab, rgb[:, k], n1) for k in range(3)],
                                axis=1) / counts[:, None]
            dcm = mean_rgb[la] - mean_rgb[lb]
            ok = np.einsum("nk,nk->n", dcm, dcm) <= cfg.region_color_threshold ** 2
            if ok.any():
                _, merged = _components(n1, la[ok], lb[ok])
                lab = merged[lab]
                n1 = int(lab.max()) + 1
                counts = np.bincount(lab, minlength=n1)
    keep = (counts >= cfg.min_cluster_size) & (counts <= cfg.max_cluster_size)
    remap = np.full(n1, -1, np.int64)
    remap[keep] = np.arange(int(keep.sum()))
    return remap[lab], int(keep.sum())



def point_classes(rgb: np.ndarray, cfg: DetectorConfig) -> np.ndarray:
    """(N,) int8 class of colours (N, 3) in 0..255 by numpy indexing into the 64^3 table."""
    lut = class_lut(cfg)
    with np.errstate(invalid="ignore"):
        q = np.clip(rgb, 0, 255).astype(np.uint8) >> 2
    cell = q[:, 0].astype(np.intp) << 12
    cell |= q[:, 1].astype(np.intp) << 6
    cell |= q[:, 2]
    return lut[cell]


def numpy_self_mask(xyz: np.ndarray, segments: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(N,) bool: points (N, 3) inside any capsule (segment (2, 3) and radius)."""
    inside = np.zeros(len(xyz), bool)
    if len(xyz) == 0:
        return inside
    p_lo, p_hi = xyz.min(axis=0), xyz.max(axis=0)
    for (a, b), r in zip(segments, radii):
        lo, hi = np.minimum(a, b) - r, np.maximum(a, b) + r
        if np.any(lo > p_hi) or np.any(hi < p_lo):
            continue  # the capsule is clear of every point
        near = np.flatnonzero((xyz >= lo).all(axis=1) & (xyz <= hi).all(axis=1))
        if len(near) == 0:
            continue
        q = xyz[near]
        ab = b - a
        t = np.clip((q - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
        d = q - a - t[:, None] * ab
        inside[near[np.einsum("nk,nk->n", d, d) <= r * r]] = True
    return inside




def _noisy_frame(seed, h=60, w=80):
    """Depth steps, colour noise in two colour classes, holes, NaN colours."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:h, 0:w]
    cloud = np.zeros((h, w, 6), np.float32)
    cloud[..., 0], cloud[..., 1] = (u - w / 2) * 0.004, (v - h / 2) * 0.004
    cloud[..., 2] = 0.6 + 0.03 * (rng.random((h, w)) < 0.1) + 0.05 * (u > w // 2)
    base = np.where((u < w // 3)[..., None], [200, 30, 30], [40, 60, 200])
    cloud[..., 3:] = base + rng.normal(scale=12, size=(h, w, 3))
    cloud[rng.random((h, w)) < 0.1, 2] = np.nan
    cloud[rng.random((h, w)) < 0.01, 3] = np.nan
    return cloud


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("gate", [True, False])
def test_region_growing_kernel_gives_the_grid_versions_labels(seed, gate):
    cloud = _noisy_frame(seed)
    cfg = DetectorConfig(join_same_hsv_class=gate, min_cluster_size=3,
                         region_color_threshold=25.0 + 10 * (seed % 2),
                         point_color_threshold=20.0 + 5 * seed)
    idx, pts = _crop_points(cloud, cfg)
    cls = point_classes(pts[:, 3:], cfg)
    if gate:
        keep = cls > 0
        idx, pts, cls = idx[keep], pts[keep], cls[keep]
    got_idx, got_cls = crop_classify(cloud, cfg)
    np.testing.assert_array_equal(got_idx, idx)
    np.testing.assert_array_equal(got_cls, cls)
    key = cls if gate else None
    want, n_want = grid_grow_regions(idx, pts, key, cloud.shape[1], cfg)
    got, n_got = grow_regions(idx, pts, key, cloud.shape[1], cfg)
    assert n_got == n_want and n_want > 1
    np.testing.assert_array_equal(got, want)


def test_arm_capsules_follow_the_seed_kinematics():
    robot = resolve_robot("seed_measured")
    X_AC = seed_X_AC()
    cfg = DetectorConfig()
    for q in ([0.0] * 5, [-2.4, 0.0, 0.6, 0.0, 0.0], [0.3, -0.4, 1.1, 0.2, -0.5]):
        p, _ = forward_kinematics(np.asarray(q), robot.link_lengths_m, robot.offsets)
        X_CA = X_AC.inverse()
        pC = (X_CA.rotation().matrix() @ p.T).T + X_CA.translation()
        seg, radii = robot_capsules_C(q, robot, X_AC, cfg)
        np.testing.assert_allclose(seg[:, 0], pC[:-1], atol=1e-12)
        np.testing.assert_allclose(seg[:, 1], pC[1:], atol=1e-12)
        assert radii[-1] == cfg.shinai_radius_m + cfg.self_margin_m


def test_capsule_kernel_matches_numpy():
    rng = np.random.default_rng(3)
    xyz = rng.uniform(-0.3, 0.3, size=(5000, 3)).astype(np.float32)
    seg = rng.uniform(-0.2, 0.2, size=(5, 2, 3)).astype(np.float32)
    radii = rng.uniform(0.02, 0.08, size=5)
    want = numpy_self_mask(xyz, seg, radii)
    assert want.any()
    np.testing.assert_array_equal(self_mask(xyz, seg, radii), want)
