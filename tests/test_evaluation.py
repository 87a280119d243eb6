"""DTU point-cloud scoring and BlendedMVS depth metrics against naive implementations written here, known
answers, error messages and the ``python -m gcmvs.evaluate`` command line.

Float comparisons (error model): float64 results against float64 references round ~10–10³ times at
eps ≈ 2.2e-16 relative to O(1)–O(10³) magnitudes, ≲ 1e-13 relative, below the 1e-12 … 1e-9 tolerances
used; float32 comparisons carry their own comment.
The known-answer tolerances (abs 0.02 mm on 0.5 mm offsets) are the point samplings' geometry, not
float error: the clouds are sampled at 0.2–0.4 mm spacing."""

from __future__ import annotations

import csv
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import scipy.io
import torch
from scipy.spatial import cKDTree

from gcmvs.data.errors import MVSFormatError
from gcmvs.data.synthetic import generate
from gcmvs.data.synthetic.evalgt import write_dtu_eval_gt
from gcmvs.evaluation import dtu
from gcmvs.evaluation.blendedmvs import evaluate_depth_maps
from gcmvs.evaluation.dtu import (
    evaluate_dtu,
    evaluate_dtu_scans,
    find_reconstructions,
    load_dtu_gt,
    reduce_points,
    reduction_index,
    write_scores_csv,
    write_scores_markdown,
)

REPO = Path(__file__).resolve().parents[1]


# --- naive references
def naive_reduction(points: np.ndarray, min_dist: float, seed: int) -> np.ndarray:
    """O(N²): visit in the seeded order, keep a point unless a kept one is within min_dist."""
    kept: list[int] = []
    for i in np.random.default_rng(seed).permutation(len(points)):
        if not kept or np.sqrt(((points[kept] - points[i]) ** 2).sum(axis=1)).min() > min_dist:
            kept.append(int(i))
    return np.sort(np.array(kept, dtype=np.int64))


def kdtree_reduction(points: np.ndarray, min_dist: float, seed: int) -> np.ndarray:
    """DTUeval-python's reduction: ball query of every point, then one pass in the seeded order."""
    order = np.random.default_rng(seed).permutation(len(points))
    shuffled = points[order]
    neighbours = cKDTree(shuffled).query_ball_point(shuffled, min_dist, return_sorted=False)
    keep = np.ones(len(points), bool)
    for i, ids in enumerate(neighbours):
        if keep[i]:
            keep[ids] = False
            keep[i] = True
    return np.sort(order[keep])


def matlab_max_dist_cp(
    targets: np.ndarray, queries: np.ndarray, bb: np.ndarray, max_dist: float
) -> np.ndarray:
    """MaxDistCP.m: 60 mm blocks from BB(1,:), exact 1-NN among the targets of the block ± 60 mm."""
    dist = np.full(len(queries), max_dist)
    blocks = np.floor((bb[1] - bb[0]) / max_dist).astype(int)
    for x in range(blocks[0] + 1):
        for y in range(blocks[1] + 1):
            for z in range(blocks[2] + 1):
                low = bb[0] + np.array([x, y, z]) * max_dist
                high = low + max_dist
                in_q = ((queries >= low) & (queries < high)).all(axis=1)
                in_t = ((targets >= low - max_dist) & (targets < high + max_dist)).all(axis=1)
                if in_q.any() and in_t.any():
                    dist[in_q] = cKDTree(targets[in_t]).query(queries[in_q])[0]
    return dist


def naive_dtu(
    points: np.ndarray,
    gt_root: Path,
    scan: int,
    max_dist: float = 20.0,
    downsample: float | None = 0.2,
    seed: int = 0,
) -> dict[str, float]:
    """PointCompareMain.m + ComputeStat_web.m, read straight from the files."""
    stl = np.asarray(o3d.io.read_point_cloud(str(gt_root / f"Points/stl/stl{scan:03d}_total.ply")).points)
    m = scipy.io.loadmat(gt_root / f"ObsMask/ObsMask{scan}_10.mat")
    plane = scipy.io.loadmat(gt_root / f"ObsMask/Plane{scan}.mat")["P"].ravel()
    obs, bb, res = m["ObsMask"], m["BB"], m["Res"].item()
    data = points[np.isfinite(points).all(axis=1)]
    if downsample:
        data = data[kdtree_reduction(data, downsample, seed)]
    d_data = matlab_max_dist_cp(stl, data, bb, 60.0)
    d_stl = matlab_max_dist_cp(data, stl, bb, 60.0)
    v = (data - bb[0]) / res + 1
    qv = (np.sign(v) * np.floor(np.abs(v) + 0.5)).astype(int)  # MATLAB round: halves away from zero
    in_grid = ((qv >= 1) & (qv <= np.array(obs.shape))).all(axis=1)
    in_mask = np.zeros(len(data), bool)
    in_mask[in_grid] = obs[tuple((qv[in_grid] - 1).T)].astype(bool)
    above = np.c_[stl, np.ones(len(stl))] @ plane > 0
    acc_d, comp_d = d_data[in_mask], d_stl[above]
    acc, comp = acc_d[acc_d < max_dist].mean(), comp_d[comp_d < max_dist].mean()
    return {"acc": acc, "comp": comp, "overall": (acc + comp) / 2}


def naive_bilinear(img: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """Bilinear resize with half-pixel centres (align_corners=False), edges clamped, one pixel at a time."""
    h, w = img.shape
    out = np.zeros((out_h, out_w))
    for r in range(out_h):
        for c in range(out_w):
            y = max((r + 0.5) * h / out_h - 0.5, 0.0)
            x = max((c + 0.5) * w / out_w - 0.5, 0.0)
            y0, x0 = int(y), int(x)
            y1, x1 = min(y0 + 1, h - 1), min(x0 + 1, w - 1)
            fy, fx = y - y0, x - x0
            out[r, c] = (1 - fy) * ((1 - fx) * img[y0, x0] + fx * img[y0, x1]) + fy * (
                (1 - fx) * img[y1, x0] + fx * img[y1, x1]
            )
    return out


# --- fixtures
@pytest.fixture(scope="module")
def synthetic_gt(tmp_path_factory) -> Path:
    """One synthetic DTU test scan (scan 1) with its evaluation ground truth."""
    root = tmp_path_factory.mktemp("dtu_test")
    generate("dtu_test", root, scenes=1, views=4, height=128, width=160, seed=0, progress=False)
    return root


@pytest.fixture(scope="module")
def noisy_recon(synthetic_gt) -> np.ndarray:
    """A fused-cloud-like reconstruction of scan 1: noisy, denser than 0.2 mm, a hole, a biased patch,
    floating outliers (some in the mask, some beyond 20 mm) and NaN points."""
    rng = np.random.default_rng(5)
    stl = np.asarray(o3d.io.read_point_cloud(str(synthetic_gt / "Points/stl/stl001_total.ply")).points)
    centre = stl[0]
    keep = np.linalg.norm(stl - centre, axis=1) > 15
    surface = np.repeat(stl[keep], 2, axis=0) + rng.normal(0, 0.3, (2 * keep.sum(), 3))
    surface[surface[:, 0] > np.median(surface[:, 0])] += [0, 0, 0.4]
    lo, hi = stl.min(axis=0), stl.max(axis=0)
    outliers = rng.uniform(lo - 30, hi + 30, (3000, 3))
    nan = np.full((7, 3), np.nan)
    return rng.permutation(np.concatenate([surface, outliers, nan]))


def _write_ply(path: Path, points: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)))
    return path


def _plane_grid(spacing: float, half: float, normal: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """A square grid of points on the plane through ``origin`` with unit ``normal``."""
    u = np.cross(normal, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    t = np.arange(-half, half + spacing / 2, spacing)
    a, b = (g.ravel() for g in np.meshgrid(t, t))
    return origin + a[:, None] * u + b[:, None] * v


NORMAL = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
ORIGIN = np.array([10.0, -20.0, 500.0])


@pytest.fixture(scope="module")
def plane_gt(tmp_path_factory) -> tuple[Path, np.ndarray]:
    """Scan 7: a tilted plane sampled every 0.25 mm (so the 0.2 mm reduction keeps every point), its table
    plane 5 mm below, an observation mask 30 mm around it."""
    root = tmp_path_factory.mktemp("plane_gt")
    stl = _plane_grid(0.25, 20.0, NORMAL, ORIGIN)
    table = np.r_[NORMAL, -NORMAL @ ORIGIN + 5.0]
    write_dtu_eval_gt(root, 7, stl, table, res=2.0, margin=30.0)
    return root, stl


# --- reduction
@pytest.mark.parametrize("seed", [0, 3])
def test_reduction_equals_naive_loop(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    points = rng.uniform(0, [3.0, 3.0, 0.3], (2000, 3))  # ~7 neighbours within 0.2 mm per point
    expected = naive_reduction(points, 0.2, seed)
    assert 100 < len(expected) < 1500
    np.testing.assert_array_equal(reduction_index(points, 0.2, seed), expected)
    # the chunked path (kept-point tree) and the slab-parallel pair search give the same set
    monkeypatch.setattr(dtu, "_MIN_SLAB", 150)
    np.testing.assert_array_equal(reduction_index(points, 0.2, seed, chunk=333, workers=5), expected)
    np.testing.assert_array_equal(reduce_points(points, 0.2, seed), points[expected])


def test_dense_reduction_equals_naive_loop(monkeypatch):
    # coincident points (a degenerate depth map), a 0.06 mm ball and ordinary points; a small max_pairs cuts
    # the visiting order into many steps, whose first points are kept or dropped against the kept tree
    rng = np.random.default_rng(7)
    ordinary = rng.uniform(0, [3.0, 3.0, 0.3], (1200, 3))
    coincident = np.repeat([[1.0, 1.0, 0.1]], 400, axis=0)
    ball = [2.0, 0.5, 0.2] + rng.uniform(-0.03, 0.03, (400, 3))
    points = rng.permutation(np.concatenate([ordinary, coincident, ball]))
    cuts, visiting_prefix = [], dtu._visiting_prefix

    def prefix(*args):
        cuts.append(visiting_prefix(*args))
        return cuts[-1]

    monkeypatch.setattr(dtu, "_visiting_prefix", prefix)
    for seed in (0, 3):
        expected = naive_reduction(points, 0.2, seed)
        steps = {}
        for max_pairs in (64, 5000, 10**9):
            cuts.clear()
            np.testing.assert_array_equal(reduction_index(points, 0.2, seed, max_pairs=max_pairs), expected)
            steps[max_pairs] = len(cuts)
        assert steps[10**9] == 0 and 1 <= steps[5000] < steps[64]


@pytest.mark.parametrize("name", ["uniform", "grid", "ball", "coincident and far"])
def test_pair_bound_is_an_upper_bound(name):
    rng = np.random.default_rng(8)
    points = {
        "uniform": lambda: rng.uniform(0, 10, (5000, 3)),
        "grid": lambda: np.stack(np.meshgrid(*[np.arange(12) * 0.2] * 3), -1).reshape(-1, 3),
        "ball": lambda: rng.uniform(0, 0.05, (300, 3)),
        "coincident and far": lambda: np.r_[
            np.zeros((200, 3)), rng.uniform(0, 1, (500, 3)), [[1e12, -1e12, 3.0]]
        ],
    }[name]()
    n, pairs = len(points), len(cKDTree(points).query_pairs(0.2, output_type="ndarray"))
    tight = dtu._pair_bound(points, 0.2, 0)  # limit 0: the neighbour-cell bound
    loose = dtu._pair_bound(points, 0.2, n * (n - 1) // 2 - 1)  # the 27 Σ n² one where that is below
    assert pairs <= tight <= loose
    if name == "ball":  # inside 2 x 2 x 2 cells: every point is in every other's 3 x 3 x 3 cells
        assert tight == pairs == n * (n - 1) // 2


def test_reduction_spacing_coverage_determinism(monkeypatch):
    monkeypatch.setattr(dtu, "_MIN_SLAB", 5000)
    rng = np.random.default_rng(1)
    xy = rng.uniform(-10, 10, (60000, 2))
    points = np.c_[xy, np.sin(xy[:, 0])] + rng.normal(0, 0.05, (60000, 3))
    index = reduction_index(points, 0.2, seed=0, chunk=20000, workers=3)
    kept = points[index]
    spacing = cKDTree(kept).query(kept, k=2)[0][:, 1]
    assert spacing.min() >= 0.2
    assert cKDTree(kept).query(points)[0].max() <= 0.2
    np.testing.assert_array_equal(index, reduction_index(points, 0.2, seed=0))
    np.testing.assert_array_equal(index, kdtree_reduction(points, 0.2, 0))
    other = reduction_index(points, 0.2, seed=1)
    assert not np.array_equal(index, other) and abs(len(other) - len(index)) < 0.02 * len(index)


def test_reduction_is_not_a_voxel_average():
    # voxel_down_sample leaves points closer than 0.2 mm; the DTU reduction never does
    rng = np.random.default_rng(2)
    points = rng.uniform(0, [3.0, 3.0, 0.2], (20000, 3))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    voxel = np.asarray(cloud.voxel_down_sample(0.2).points)
    assert cKDTree(voxel).query(voxel, k=2)[0][:, 1].min() < 0.1
    kept = reduce_points(points)
    assert cKDTree(kept).query(kept, k=2)[0][:, 1].min() >= 0.2


def test_reduction_rejects_bad_input():
    with pytest.raises(ValueError, match=r"\[N, 3\]"):
        reduce_points(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="finite"):
        reduce_points(np.array([[0.0, 0.0, np.nan]]))
    with pytest.raises(ValueError, match="min_dist"):
        reduce_points(np.zeros((5, 3)), min_dist=0.0)
    assert reduce_points(np.zeros((0, 3))).shape == (0, 3)


# --- scores against the naive MATLAB-style implementation
def test_evaluate_matches_naive_matlab(synthetic_gt, noisy_recon):
    gt = load_dtu_gt(synthetic_gt, 1)
    for downsample in (0.2, None):
        ours = evaluate_dtu(noisy_recon, gt, downsample=downsample, seed=4)
        ref = naive_dtu(noisy_recon, synthetic_gt, 1, downsample=downsample, seed=4)
        for key in ("acc", "comp", "overall"):
            assert ours[key] == pytest.approx(ref[key], rel=1e-12), (downsample, key)
    assert 0.2 < ours["acc"] < 2 and 0.2 < ours["comp"] < 3
    assert ours["n_nan_dropped"] == 7
    assert ours["n_points"] == len(noisy_recon) - 7
    assert 0 < ours["n_points_in_mask"] < ours["n_points"]
    assert 0 < ours["n_gt_above_plane"] < len(gt.stl)


def test_nan_points_are_dropped_and_counted(synthetic_gt, noisy_recon):
    gt = load_dtu_gt(synthetic_gt, 1)
    finite = noisy_recon[np.isfinite(noisy_recon).all(axis=1)]
    with_nan = np.concatenate([finite, [[np.inf, 0.0, 0.0], [0.0, np.nan, 1.0]]])
    a, b = evaluate_dtu(with_nan, gt, downsample=None), evaluate_dtu(finite, gt, downsample=None)
    assert a["n_nan_dropped"] == 2 and b["n_nan_dropped"] == 0
    assert (a["acc"], a["comp"]) == (b["acc"], b["comp"])


# --- known answers
def test_shifted_plane_scores_the_shift(plane_gt):
    root, stl = plane_gt
    gt = load_dtu_gt(root, 7)
    assert gt.stl.shape == stl.shape and gt.obs_mask.dtype == bool
    same = evaluate_dtu(stl, gt)
    assert same["n_points"] == len(stl)  # 0.25 mm apart: the reduction keeps everything
    assert same["acc"] == pytest.approx(0.0, abs=1e-9) and same["comp"] == pytest.approx(0.0, abs=1e-9)
    shifted = evaluate_dtu(stl + 0.5 * NORMAL, gt)
    assert shifted["acc"] == pytest.approx(0.5, abs=0.02) and shifted["comp"] == pytest.approx(0.5, abs=0.02)
    assert shifted["overall"] == pytest.approx(0.5, abs=0.02)
    assert shifted["n_gt_above_plane"] == len(stl) and shifted["n_points_in_mask"] == len(stl)


def test_far_points_are_dropped_not_capped(plane_gt):
    root, stl = plane_gt
    gt = load_dtu_gt(root, 7)
    recon = stl + 0.5 * NORMAL
    base = evaluate_dtu(recon, gt)
    cluster = _plane_grid(0.5, 3.0, NORMAL, ORIGIN)
    far = evaluate_dtu(np.concatenate([recon, cluster + 25 * NORMAL]), gt)  # in the 30 mm mask, ≥ 20 mm off
    assert far["n_points_in_mask"] == base["n_points_in_mask"] + len(cluster)
    # Error model: the same float64 distances of the same points (the far cluster only adds rows): equal up to
    # the order of the mean's sum, ~n·2.2e-16·acc ≈ 1e-13 for n ~ 10^3 and acc ≲ 1 mm.
    assert far["acc"] == pytest.approx(base["acc"], abs=1e-12)
    assert far["comp"] == pytest.approx(base["comp"], abs=1e-12)
    near = evaluate_dtu(np.concatenate([recon, cluster + 15 * NORMAL]), gt)  # < 20 mm: counted
    n = base["n_points_in_mask"]
    # the cluster points lie 15 mm from the plane up to the float32 cloud's rounding (~eps·|x| ≈ 1e-4 mm on
    # coordinates ~500 mm), ~1e-5 relative per point and far less in the mean: rel 1e-6 on the mixed mean
    assert near["acc"] == pytest.approx((n * base["acc"] + 15 * len(cluster)) / (n + len(cluster)), rel=1e-6)


def test_points_outside_mask_or_below_plane_do_not_count(plane_gt):
    root, stl = plane_gt
    gt = load_dtu_gt(root, 7)
    recon = stl + 0.5 * NORMAL
    outside = evaluate_dtu(np.concatenate([recon, recon[:100] + 45 * NORMAL]), gt)  # beyond the mask
    assert outside["n_points_in_mask"] == len(stl) and outside["acc"] == pytest.approx(0.5, abs=1e-9)
    # GT below the table plane is not asked to be reconstructed
    below = np.c_[gt.stl, np.ones(len(gt.stl))] @ gt.plane < 0
    assert not below.any()
    lifted = dtu.DTUGroundTruth(gt.stl, gt.obs_mask, gt.bb, gt.res, gt.plane - [0, 0, 0, 1e3])
    empty = evaluate_dtu(recon, lifted)
    assert empty["n_gt_above_plane"] == 0 and np.isnan(empty["comp"]) and np.isnan(empty["overall"])


def test_mask_voxel_rounding_matches_matlab():
    mask = np.zeros((4, 1, 1), bool)
    mask[1] = True
    bb = np.array([[0.0, 0.0, 0.0], [6.0, 1.0, 1.0]])
    # x = 1.0 is voxel index 0.5: MATLAB rounds the 1-based 1.5 up to voxel 2 (0-based 1); rint would give 0
    pts = np.array([[0.99, 0, 0], [1.0, 0, 0], [2.99, 0, 0], [3.0, 0, 0], [2.0, 1.0, 0], [2.0, 0, -1.01]])
    np.testing.assert_array_equal(
        dtu.points_in_mask(pts, mask, bb, 2.0), [False, True, True, False, False, False]
    )


def test_mask_test_equals_naive_per_point_lookup():
    # a random mask and points around and beyond its grid on every axis (the voxel index is built axis by
    # axis, so a point outside on one axis must not be looked up with the others): one MATLAB round and one
    # look-up per point, in float64 like the implementation, so the answers agree exactly
    rng = np.random.default_rng(2)
    mask = rng.random((7, 5, 9)) < 0.5
    bb = np.array([[-3.0, 10.0, 100.0], [9.0, 18.0, 116.0]])
    pts = rng.uniform(bb[0] - 6, bb[1] + 6, (4000, 3))
    expected = []
    for p in pts:
        v = (p - bb[0]) / 2.0 + 1
        q = (np.sign(v) * np.floor(np.abs(v) + 0.5)).astype(int)  # MATLAB round
        expected.append(bool(((q >= 1) & (q <= mask.shape)).all() and mask[tuple(q - 1)]))
    assert 0 < sum(expected) < len(pts) // 2
    np.testing.assert_array_equal(dtu.points_in_mask(pts, mask, bb, 2.0), expected)


def test_bounded_distances_equal_unbounded_below_the_bound():
    # the bound only stops the search: below it the distances are those of a brute-force float64 search
    # (exact to rounding of the sum of squares, 1e-12 relative), at or above it they come back as inf
    rng = np.random.default_rng(3)
    targets = rng.uniform(0, 10, (500, 3))
    queries = np.concatenate([rng.uniform(-2, 12, (300, 3)), rng.uniform(30, 40, (20, 3))])
    select = rng.random(len(queries)) < 0.8
    brute = np.sqrt(((queries[select, None] - targets[None]) ** 2).sum(-1)).min(axis=1)
    source, tree = dtu._kd_tree(queries), dtu._kd_tree(targets)
    for below in (np.inf, 1.0, 20.0):
        got = dtu.nn_distances(source, select, tree, below)
        near = brute < below * (1 - 1e-9)
        np.testing.assert_allclose(got[near], brute[near], rtol=1e-12)
        assert np.isinf(got[brute >= below]).all()
    assert (brute >= 20).sum() == (select[300:]).sum() > 0


def test_block_tiling_matches_maxdistcp():
    # floor(130 / 60) + 1 = 3 blocks in x: [0, 180); a point just below BB[0] is outside although its voxel
    # (0) is in the grid, and MATLAB gives it 60 mm
    bb = np.array([[0.0, 0.0, 0.0], [130.0, 10.0, 10.0]])
    pts = np.array([[179.9, 5, 5], [180.0, 5, 5], [-0.01, 5, 5], [0.0, 59.9, 0.0]])
    np.testing.assert_array_equal(dtu.points_in_blocks(pts, bb), [True, False, False, True])
    np.testing.assert_array_equal(matlab_max_dist_cp(pts, pts, bb, 60.0) < 60, [True, False, False, True])


# --- errors
def test_empty_reconstruction(plane_gt):
    gt = load_dtu_gt(plane_gt[0], 7)
    with pytest.raises(ValueError, match="no points"):
        evaluate_dtu(np.zeros((0, 3)), gt)
    with pytest.raises(ValueError, match="no points.*3 NaN"):
        evaluate_dtu(np.full((3, 3), np.nan), gt)


def _empty_ply(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(
        b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
        b"property float z\nend_header\n"
    )
    return path


def test_ground_truth_errors_name_the_file(plane_gt, tmp_path):
    root, stl = plane_gt
    with pytest.raises(FileNotFoundError, match=r"stl008_total\.ply: STL ground truth not found"):
        load_dtu_gt(root, 8)
    bad = tmp_path / "gt"
    write_dtu_eval_gt(bad, 3, stl, np.r_[NORMAL, 0.0])
    mask_file, plane_file = bad / "ObsMask/ObsMask3_10.mat", bad / "ObsMask/Plane3.mat"
    m = scipy.io.loadmat(mask_file)
    scipy.io.savemat(mask_file, {"ObsMask": m["ObsMask"][:, :, 0], "BB": m["BB"], "Res": m["Res"]})
    with pytest.raises(MVSFormatError, match=r"ObsMask3_10\.mat: ObsMask must be a 3-D voxel grid"):
        load_dtu_gt(bad, 3)
    scipy.io.savemat(mask_file, {"ObsMask": m["ObsMask"].astype(float), "BB": m["BB"], "Res": m["Res"]})
    with pytest.raises(MVSFormatError, match=r"ObsMask3_10\.mat: ObsMask must be logical or integer"):
        load_dtu_gt(bad, 3)
    scipy.io.savemat(mask_file, {"ObsMask": m["ObsMask"], "BB": m["BB"]})
    with pytest.raises(MVSFormatError, match=r"ObsMask3_10\.mat: observation mask: no variable Res"):
        load_dtu_gt(bad, 3)
    scipy.io.savemat(mask_file, {"ObsMask": m["ObsMask"], "BB": m["BB"], "Res": m["Res"]})
    scipy.io.savemat(plane_file, {"P": np.ones(3)})
    with pytest.raises(MVSFormatError, match=r"Plane3\.mat: P must be 4 finite numbers"):
        load_dtu_gt(bad, 3)
    plane_file.write_bytes(b"not a mat file at all")
    with pytest.raises(MVSFormatError, match=r"Plane3\.mat: ground plane: not a readable MATLAB file"):
        load_dtu_gt(bad, 3)
    _empty_ply(bad / "Points/stl/stl003_total.ply")
    with pytest.raises(MVSFormatError, match=r"stl003_total\.ply: STL ground truth: the PLY file has no"):
        load_dtu_gt(bad, 3)


def test_reconstruction_errors_name_the_file(plane_gt, tmp_path):
    root, stl = plane_gt
    empty = _empty_ply(tmp_path / "rec" / "mvsnet007_l3.ply")
    with pytest.raises(MVSFormatError, match=rf"{re.escape(str(empty))}: reconstruction: the PLY file"):
        evaluate_dtu_scans(tmp_path / "rec", root)
    empty.write_text("solid ascii\n")
    with pytest.raises(MVSFormatError, match=r"mvsnet007_l3\.ply: reconstruction: not a PLY file"):
        evaluate_dtu_scans(tmp_path / "rec", root)
    _write_ply(empty, np.full((4, 3), np.nan))
    with pytest.raises(MVSFormatError, match=r"mvsnet007_l3\.ply: reconstruction: 4 of 4 vertices have NaN"):
        evaluate_dtu_scans(tmp_path / "rec", root)
    with pytest.raises(FileNotFoundError, match=r"mvsnet009_l3\.ply: reconstruction of scan 9 not found"):
        evaluate_dtu_scans(tmp_path / "rec", root, scans=[9])
    write_dtu_eval_gt(tmp_path / "gt", 7, stl, np.r_[NORMAL, 0.0])
    (tmp_path / "gt" / "ObsMask" / "ObsMask7_10.mat").unlink()
    _write_ply(empty, stl)
    with pytest.raises(FileNotFoundError, match=r"ObsMask7_10\.mat: observation mask of scan 7 not found"):
        evaluate_dtu_scans(tmp_path / "rec", tmp_path / "gt")


def test_find_reconstructions(tmp_path):
    for scan in (1, 4, 23):
        _write_ply(tmp_path / "a" / f"mvsnet{scan:03d}_l3.ply", np.zeros((1, 3)))
    _write_ply(tmp_path / "a" / "other.ply", np.zeros((1, 3)))
    assert list(find_reconstructions(tmp_path / "a")) == [1, 4, 23]
    assert list(find_reconstructions(tmp_path / "a", [23, 1])) == [23, 1]
    found = find_reconstructions(str(tmp_path / "*" / "mvsnet*_l3.ply"))
    assert found[4] == tmp_path / "a" / "mvsnet004_l3.ply"
    with pytest.raises(ValueError, match=r"other\.ply: matched .* gives no scan number"):
        find_reconstructions(str(tmp_path / "a" / "*.ply"))
    with pytest.raises(FileNotFoundError, match=r"no reconstruction of scan\(s\) 9"):
        find_reconstructions(str(tmp_path / "a" / "mvsnet*"), [1, 9])
    with pytest.raises(FileNotFoundError, match="reconstruction folder not found"):
        find_reconstructions(tmp_path / "missing")


def test_score_tables(tmp_path):
    rows = [
        {
            "scan": 1,
            "acc": 0.3,
            "comp": 0.2,
            "overall": 0.25,
            "n_points": 10,
            "n_points_in_mask": 8,
            "n_gt_above_plane": 9,
            "n_nan_dropped": 0,
        },
        {
            "scan": 4,
            "acc": 0.5,
            "comp": 0.6,
            "overall": 0.55,
            "n_points": 20,
            "n_points_in_mask": 18,
            "n_gt_above_plane": 19,
            "n_nan_dropped": 2,
        },
    ]
    write_scores_csv(rows, tmp_path / "s.csv")
    write_scores_markdown(rows, tmp_path / "s.md")
    table = list(csv.reader((tmp_path / "s.csv").open()))
    assert table[0] == ["scan", *dtu.SCORE_KEYS]
    assert table[2][:5] == ["4", "0.500000", "0.600000", "0.550000", "20"]
    assert table[3] == ["mean", "0.400000", "0.400000", "0.400000", "", "", "", ""]
    md = (tmp_path / "s.md").read_text().splitlines()
    assert md[0].startswith("| scan | acc | comp | overall |") and md[-1].startswith("| mean | 0.4000 |")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.csv", "s.md"]  # no temporary files left


# --- command line
def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gcmvs.evaluate", *args], cwd=REPO, capture_output=True, text=True, timeout=120
    )


def test_cli_end_to_end(synthetic_gt, noisy_recon, tmp_path):
    finite = noisy_recon[np.isfinite(noisy_recon).all(axis=1)]  # a PLY with NaN points is refused as corrupt
    _write_ply(tmp_path / "fused" / "mvsnet001_l3.ply", finite)
    proc = _cli(
        "dtu",
        "--recon",
        str(tmp_path / "fused"),
        "--gt",
        str(synthetic_gt),
        "--scans",
        "1",
        "--out",
        str(tmp_path / "scores"),
    )
    assert proc.returncode == 0, proc.stderr
    table = list(csv.reader((tmp_path / "scores" / "dtu_scores.csv").open()))
    # the PLY stores float64 points, so the scores equal the in-process ones
    expected = evaluate_dtu(finite, load_dtu_gt(synthetic_gt, 1))
    assert table[1][0] == "1" and float(table[1][1]) == pytest.approx(expected["acc"], abs=1e-6)
    assert float(table[2][3]) == pytest.approx(expected["overall"], abs=1e-6)
    assert "| 1 |" in proc.stdout and "| mean |" in proc.stdout
    assert (tmp_path / "scores" / "dtu_scores.md").read_text().count("\n") == 4


def test_cli_errors_are_one_line(tmp_path):
    proc = _cli("dtu", "--recon", str(tmp_path), "--gt", str(tmp_path / "nowhere"), "--out", str(tmp_path))
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0 and "nowhere" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = _cli("dtu", "--recon", str(tmp_path / "none"), "--gt", str(tmp_path), "--out", str(tmp_path))
    assert proc.returncode == 1 and proc.stderr.startswith("gcmvs.evaluate: error: ")
    assert proc.stderr.strip().count("\n") == 0


def test_cli_truncated_ply_is_one_line(plane_gt, tmp_path):
    # an interrupted copy: the header declares every vertex, the body holds a third of them
    from gcmvs.fusion import write_ply

    root, stl = plane_gt
    path = tmp_path / "fused" / "mvsnet007_l3.ply"
    write_ply(path, stl, np.zeros(stl.shape, np.uint8))
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 3])
    proc = _cli("dtu", "--recon", str(tmp_path / "fused"), "--gt", str(root), "--out", str(tmp_path / "out"))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0
    assert proc.stderr.startswith(f"gcmvs.evaluate: error: {path}: reconstruction: ")
    assert f"declares {len(stl)} vertices" in proc.stderr and "truncated" in proc.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


# --- BlendedMVS
def test_blendedmvs_matches_naive_loop():
    rng = np.random.default_rng(0)
    h, w = 12, 16
    items, per_image = [], []
    for k in range(4):
        gt = rng.uniform(400, 600, (h, w))
        mask = rng.random((h, w)) > 0.3
        interval = float(rng.uniform(1, 3))
        small = (gt[::2, ::2] + rng.normal(0, 4, (h // 2, w // 2))) if k != 2 else gt + 5.0  # k=2: full size
        if k == 3:
            mask[:] = False  # no valid pixel: skipped
        items.append((small, gt, mask, interval))
        if mask.any():
            pred = naive_bilinear(small, h, w) if small.shape != gt.shape else small
            err = [abs(pred[r, c] - gt[r, c]) / interval for r in range(h) for c in range(w) if mask[r, c]]
            err = np.array(err)
            per_image.append((err.mean(), 100 * np.mean(err > 1), 100 * np.mean(err > 3)))
    out = evaluate_depth_maps(items, out_size=(h, w))
    expected = np.mean(per_image, axis=0)
    assert out["n_images"] == 3
    assert out["epe_intervals"] == pytest.approx(expected[0], rel=1e-12)
    assert out["e1_pct_above_1_interval"] == pytest.approx(expected[1], rel=1e-12)
    assert out["e3_pct_above_3_intervals"] == pytest.approx(expected[2], rel=1e-12)
    # torch tensors are accepted as well
    torch_items = [(torch.from_numpy(p), torch.from_numpy(g), torch.from_numpy(m), i) for p, g, m, i in items]
    assert evaluate_depth_maps(torch_items, out_size=(h, w)) == out


def test_blendedmvs_rejects_wrong_gt_size():
    with pytest.raises(ValueError, match="pair 0: gt .* must both be out_size"):
        evaluate_depth_maps([(np.ones((4, 4)), np.ones((8, 8)), np.ones((8, 8), bool), 1.0)])
