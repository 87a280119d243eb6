"""Depth-map fusion: the consistency check against a naive float64 loop, the normal/dynamic rules against
literal transcriptions, ground-truth fusion of a synthetic DTU scan, real MVSNet predictions, PLY, gipuma and
bad input."""

from __future__ import annotations

import shutil
import struct
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import scipy.io
import torch
from scipy.spatial import cKDTree

from conftest import look_at
from gcmvs.data.errors import MVSFormatError
from gcmvs.data.io import read_cam, read_depth, read_image, read_pfm, write_image, write_pair, write_pfm
from gcmvs.fusion import (
    FusedCloud,
    Reprojection,
    dynamic_filter,
    export_gipuma,
    fuse_scene,
    gipuma_fuse,
    normal_filter,
    pixel_points,
    ply_name,
    reproject,
    reproject_pixels,
    scene_files,
    world_points,
    write_ply,
)
from gcmvs.fusion.__main__ import main as cli
from gcmvs.fusion.gipuma import FUSIBILE_ENV, fusibile_command
from gcmvs.geometry import backproject

REAL = Path(__file__).resolve().parents[2] / "shared" / "real" / "dtu_scan1_mvsnet_predictions"
GT_SPACING_MM = 0.2 * 640 / 160  # the generator's STL spacing at width 160


# ------------------------------------------------------------------------------------------------------------
# the consistency check


def random_scene(seed, s=3, h=16, w=20):
    """A reference and ``s`` sources around a point 10 units away; noisy depths with holes."""
    rng = np.random.default_rng(seed)
    K = np.array([[20.0, 0, (w - 1) / 2 + rng.uniform(-1, 1)], [0, 21.0, (h - 1) / 2], [0, 0, 1]])
    target = np.array([0.0, 0.0, 10.0])
    centres = np.concatenate([np.zeros((1, 3)), rng.uniform(-1.5, 1.5, (s, 3))])
    E = np.stack([look_at(c, target + rng.uniform(-0.3, 0.3, 3)) for c in centres])
    D = rng.uniform(9.0, 11.0, (s + 1, h, w)) * (rng.random((s + 1, h, w)) > 0.1)
    return K, E, D


def bilinear(img, u, v):
    """Bilinear sample, taps outside the image count as 0 (pixel centres at integer coordinates)."""
    h, w = img.shape
    x0, y0 = int(np.floor(u)), int(np.floor(v))
    total = 0.0
    for x, y, wt in (
        (x0, y0, (x0 + 1 - u) * (y0 + 1 - v)),
        (x0 + 1, y0, (u - x0) * (y0 + 1 - v)),
        (x0, y0 + 1, (x0 + 1 - u) * (v - y0)),
        (x0 + 1, y0 + 1, (u - x0) * (v - y0)),
    ):
        if 0 <= x < w and 0 <= y < h:
            total += wt * img[y, x]
    return total


def naive_reproject(K, E_ref, E_src, d_ref, d_src):
    """The reference steps pixel by pixel in float64: lift, project, sample, lift, project back."""
    h, w = d_ref.shape
    dist, rel, dep = (np.zeros((h, w)) for _ in range(3))
    Kinv = np.linalg.inv(K)
    ref_to_src = E_src @ np.linalg.inv(E_ref)
    src_to_ref = np.linalg.inv(ref_to_src)
    for y in range(h):
        for x in range(w):
            d = d_ref[y, x]
            if d <= 0:
                dist[y, x], rel[y, x] = np.inf, np.inf
                continue
            X = ref_to_src @ np.append(Kinv @ np.array([x, y, 1.0]) * d, 1)
            z = X[2]
            ds = 0.0
            if z > 1e-6:
                u, v = (K @ X[:3])[:2] / z
                ds = bilinear(d_src, u, v)
                Xs = Kinv @ np.array([u, v, 1.0]) * ds
            else:  # behind the source: treated like a miss, X'' = the source centre
                Xs = np.zeros(3)
            Xr = (src_to_ref @ np.append(Xs, 1))[:3]
            p = (K @ Xr)[:2] / Xr[2]
            dist[y, x] = np.hypot(p[0] - x, p[1] - y)
            rel[y, x] = abs(Xr[2] - d) / d
            dep[y, x] = Xr[2]
    return dist, rel, dep


def as_batch(K, E, D, dtype=torch.float64):
    s = len(E) - 1
    K_t = torch.from_numpy(K)
    return (
        torch.from_numpy(D[:1]).to(dtype),
        K_t[None],
        torch.from_numpy(E[:1]),
        torch.from_numpy(D[None, 1:]).to(dtype),
        K_t.expand(1, s, 3, 3),
        torch.from_numpy(E[None, 1:]),
    )


@pytest.mark.float_sensitive
@pytest.mark.parametrize("seed", [0, 1])
def test_reproject_matches_naive_float64_loop(seed):
    K, E, D = random_scene(seed)
    rp = reproject(*as_batch(K, E, D))
    assert rp.dist.dtype == torch.float64 and rp.dist.shape == (1, 3, 16, 20)
    consistent = 0
    for j in range(1, len(E)):
        dist, rel, dep = naive_reproject(K, E[0], E[j], D[0], D[j])
        np.testing.assert_allclose(rp.dist[0, j - 1].numpy(), dist, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(rp.rel[0, j - 1].numpy(), rel, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(rp.depth[0, j - 1].numpy(), dep, rtol=1e-9, atol=1e-9)
        consistent += int(((dist < 1) & (rel < 0.01)).sum())
    assert consistent > 0  # the comparison covers consistent pixels as well as misses
    band = reproject(*as_batch(K, E, D), rows=(5, 11))
    for got, want in zip(band, rp, strict=True):
        torch.testing.assert_close(got, want[:, :, 5:11], rtol=1e-12, atol=1e-12)

    rp32 = reproject(*as_batch(K, E, D, torch.float32))
    assert rp32.dist.dtype == torch.float32
    finite = torch.isfinite(rp.dist) & (rp.dist < 1e3)
    # Error model (float32, eps ≈ 1.19e-7): the sample position rounds by ~√10·eps·|u| ≈ 7.5e-6 px (|u| ≤ 20,
    # ~10 roundings); a bilinear tap across a hole (depth jumps ~10 per px) turns that into ~7.5e-5 in d_s,
    # ~7.5e-6 in s = 1 − d_s/z, and dist = |s|·‖c_xy − p·c_z‖/d'' (gain ≤ ~30 px here) moves by ≲ 2.3e-4 px,
    # d'' = d + s·(c_z − d) by ≲ 7.5e-5 (|c_z − d| ≈ 10): within 1e-3 + 1e-3·dist and 1e-4 + 1e-5·d''.
    # Float64 above: the same chain at eps ≈ 2.2e-16, ≲ 1e-13, within 1e-9 (1e-12 for the band: same code).
    torch.testing.assert_close(rp32.dist[finite].double(), rp.dist[finite], rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(rp32.depth.double(), rp.depth, rtol=1e-5, atol=1e-4)


def test_reproject_plane_exact():
    """Fronto-parallel plane at z = 10, the source one unit to the right: a disparity of exactly 2 px."""
    h, w = 16, 20
    K = np.array([[20.0, 0, 9.5], [0, 20.0, 7.5], [0, 0, 1]])
    E_src = np.eye(4)
    E_src[0, 3] = -1.0
    D = np.full((2, h, w), 10.0)
    rp = reproject(*as_batch(K, np.stack([np.eye(4), E_src]), D))
    dist, rel, dep = rp.dist[0, 0], rp.rel[0, 0], rp.depth[0, 0]
    inside = slice(2, None)  # ref column x lands on source column x − 2
    assert dist[:, inside].abs().max() < 1e-12 and rel[:, inside].abs().max() < 1e-12
    assert (dep[:, inside] - 10).abs().max() < 1e-12
    # Columns 0–1 land left of the image: zeros outside make them inconsistent.
    assert (dist[:, :2] > 1).all() and (rel[:, :2] > 0.01).all()


def test_reproject_pixels_matches_naive_float64_loop():
    """Chosen pixels in any order, holes included, against the naive loop; pixel_points against numpy."""
    K, E, D = random_scene(2)
    h, w = D.shape[1:]
    index = torch.from_numpy(np.random.default_rng(2).permutation(h * w)[:97])
    assert (D[0].reshape(-1)[index.numpy()] == 0).any()  # holes among the chosen pixels
    rp = reproject_pixels(*as_batch(K, E, D)[:1], index, *as_batch(K, E, D)[1:])
    assert rp.dist.shape == (1, 3, 97)
    ys, xs = np.divmod(index.numpy(), w)
    for j in range(1, len(E)):
        for got, want in zip(rp, naive_reproject(K, E[0], E[j], D[0], D[j]), strict=True):
            np.testing.assert_allclose(got[0, j - 1].numpy(), want[ys, xs], rtol=1e-9, atol=1e-9)

    depth = torch.from_numpy(D[0].reshape(-1)[index.numpy()])
    lifted = np.linalg.inv(K) @ (np.stack([xs, ys, np.ones_like(xs)]) * depth.numpy())
    world = (np.linalg.inv(E[0]) @ np.vstack([lifted, np.ones_like(xs)]))[:3].T
    got = pixel_points(index, depth, w, torch.from_numpy(K), torch.from_numpy(E[0]))
    np.testing.assert_allclose(got.numpy(), world, rtol=1e-12, atol=1e-9)
    with pytest.raises(ValueError, match="index must be"):
        reproject_pixels(*as_batch(K, E, D)[:1], torch.tensor([h * w]), *as_batch(K, E, D)[1:])


def test_reproject_no_sources_and_bad_shapes():
    K, E, D = random_scene(0, s=1)
    ref, K_ref, E_ref, src, K_src, E_src = as_batch(K, E, D)
    empty = reproject(ref, K_ref, E_ref, src[:, :0], K_src[:, :0], E_src[:, :0])
    assert empty.dist.shape == (1, 0, 16, 20)
    with pytest.raises(ValueError, match="src_K must have shape"):
        reproject(ref, K_ref, E_ref, src, K_src[:, :, :2], E_src)


# ------------------------------------------------------------------------------------------------------------
# the keep rules against literal transcriptions of the reference


def random_reprojection(seed, s, h=12, w=15):
    g = torch.Generator().manual_seed(seed)
    dist = torch.rand(1, s, h, w, generator=g, dtype=torch.float64) * 3
    rel = torch.rand(1, s, h, w, generator=g, dtype=torch.float64) * 0.012
    depth = 100 + torch.rand(1, s, h, w, generator=g, dtype=torch.float64)
    ref = 100 + torch.rand(1, h, w, generator=g, dtype=torch.float64)
    ref[0, 0, :3] = 0
    conf = torch.rand(1, h, w, generator=g, dtype=torch.float64)
    return Reprojection(dist, rel, depth), ref, conf


def literal_dynamic(rp, ref, conf, photo, thres_view):
    """The reference's loops: per source 9 level masks; the last one averages; the OR over i in [2, n − 1]."""
    dist, rel, dep = (t[0].numpy() for t in rp)
    ref, conf = ref[0].numpy(), conf[0].numpy()
    sums = [np.zeros(ref.shape, int) for _ in range(9)]
    total = np.zeros(ref.shape)
    for j in range(len(dist)):
        masks = [(dist[j] < i / 4) & (rel[j] < i / 1300) for i in range(2, 11)]
        mask = masks[-1]
        total += np.where(mask, dep[j], 0)
        for k in range(9):
            sums[k] += masks[k]
    n = 1 + len(dist)
    geo = sums[-1] >= thres_view
    for i in range(2, n):
        geo |= sums[i - 2] >= i
    return geo & (conf > photo) & (ref > 0), (total + ref) / (sums[-1] + 1)


@pytest.mark.parametrize("s", [1, 2, 5, 10])
def test_dynamic_rule_matches_literal(s):
    rp, ref, conf = random_reprojection(s, s)
    keep, fused = dynamic_filter(rp, ref, conf, photo_threshold=0.3, thres_view=min(s, 3))
    want_keep, want_fused = literal_dynamic(rp, ref, conf, 0.3, min(s, 3))
    np.testing.assert_array_equal(keep[0].numpy(), want_keep)
    np.testing.assert_allclose(fused[0].numpy(), want_fused, rtol=1e-12)
    assert 0 < want_keep.sum() < want_keep.size


def test_dynamic_rule_cases():
    """Three sources (levels i = 2, 3): two at 0.4 px suffice, two at 0.7 px need thres_view ≤ 2."""
    dist = torch.tensor([[0.4, 0.4, 9], [0.7, 0.7, 9], [0.7, 0.7, 0.7], [0.4, 9, 9]]).T.reshape(1, 3, 1, 4)
    rp = Reprojection(dist, torch.zeros_like(dist), torch.full_like(dist, 2.0))
    ref, conf = torch.ones(1, 1, 4), torch.ones(1, 1, 4)
    keep3, fused = dynamic_filter(rp, ref, conf, photo_threshold=0.3, thres_view=3)
    keep2, _ = dynamic_filter(rp, ref, conf, photo_threshold=0.3, thres_view=2)
    assert keep3.tolist() == [[[True, False, True, False]]]
    assert keep2.tolist() == [[[True, True, True, False]]]
    torch.testing.assert_close(fused, torch.tensor([[[5 / 3, 5 / 3, 7 / 4, 3 / 2]]]))
    keep, _ = dynamic_filter(rp, ref, conf * 0.3, photo_threshold=0.3, thres_view=3)  # strict confidence test
    assert not keep.any()


def test_normal_rule_matches_literal():
    rp, ref, conf = random_reprojection(7, 6)
    keep, fused = normal_filter(rp, ref, conf, conf=0.3, thres_view=2)
    agree = (rp.dist[0] < 1) & (rp.rel[0] < 0.01)
    count = agree.sum(0)
    want = (ref[0] + (rp.depth[0] * agree).sum(0)) / (count + 1)
    torch.testing.assert_close(fused[0], want)
    assert torch.equal(keep[0], (count >= 2) & (conf[0] > 0.3) & (ref[0] > 0))
    assert 0 < keep.sum() < keep.numel()


# ------------------------------------------------------------------------------------------------------------
# ground-truth depth of a synthetic DTU test scan


def assert_covers_stl(points, root):
    """Points on the scan's STL ground truth (median distance below its spacing) and covering > 80 % of it,
    inside the evaluation's observed volume as the DTU scorer counts."""
    gt = np.asarray(o3d.io.read_point_cloud(str(root / "Points" / "stl" / "stl001_total.ply")).points)
    pts = points[in_obs_mask(points, root)]
    to_gt, _ = cKDTree(gt).query(pts)
    covered, _ = cKDTree(pts).query(gt)
    assert np.median(to_gt) < GT_SPACING_MM
    assert (covered < GT_SPACING_MM).mean() > 0.8


def in_obs_mask(points, root):
    mat = scipy.io.loadmat(root / "ObsMask" / "ObsMask1_10.mat")
    obs, bb, res = mat["ObsMask"].astype(bool), mat["BB"], float(mat["Res"].item())
    idx = np.rint((points - bb[0]) / res).astype(np.int64)
    inside = np.all((idx >= 0) & (idx < obs.shape), axis=1)
    inside[inside] = obs[tuple(idx[inside].T)]
    return inside


@pytest.mark.parametrize("method", ["normal", "dynamic"])
def test_gt_depth_fuses_to_gt_surface(gt_scan, method):
    cloud = fuse_scene(gt_scan["folder"], method, "cpu", thres_view=2, progress=False)
    assert cloud.points.dtype == np.float32 and cloud.colours.dtype == np.uint8
    assert sum(cloud.kept.values()) == len(cloud.points) == len(cloud.colours)
    assert min(cloud.kept.values()) > 0

    # The first reference's points come first, coloured by its image at their pixel.
    ref = next(iter(cloud.kept))
    cam = read_cam(gt_scan["folder"] / "cams" / f"{ref:08d}_cam.txt")
    own = cloud.points[: cloud.kept[ref]].T.astype(np.float64)
    uv = cam.intrinsic @ (cam.extrinsic[:3, :3] @ own + cam.extrinsic[:3, 3:])
    u, v = np.rint(uv[:2] / uv[2]).astype(int)
    image = read_image(gt_scan["folder"] / "images" / f"{ref:08d}.jpg")
    np.testing.assert_array_equal(cloud.colours[: cloud.kept[ref]], image[v, u])

    # On the true surface (distance to the mesh), not just near it.
    mesh = o3d.t.geometry.RaycastingScene()
    mesh.add_triangles(
        o3d.core.Tensor(gt_scan["scene"].vertices.astype(np.float32)),
        o3d.core.Tensor(gt_scan["scene"].triangles.astype(np.uint32)),
    )
    to_mesh = mesh.compute_distance(o3d.core.Tensor(cloud.points)).numpy()
    assert np.median(to_mesh) < 0.01 and np.percentile(to_mesh, 95) < 0.1

    # Against the STL ground truth, inside the evaluation's observed volume as the DTU scorer does.
    assert_covers_stl(cloud.points, gt_scan["root"])


def threshold_adjacent(rp32: Reprojection, rp64: Reprojection, method: str) -> torch.Tensor:
    """``[H, W]`` reference pixels with a (source, pixel) value within float32 error of a filter threshold.

    Values are in threshold units: ``dist / 1 px`` and ``rel / 0.01`` against 1 (normal), the level
    ``max(dist / 0.25, rel · 1300)`` against 2 … 10 (dynamic). The float32 error of an entry is set by its
    conditioning: the sample position carries ~eps·W of rounding and a bilinear tap across a hole turns it
    into a depth error of ~d·eps·W (levels off by up to ~0.07 here, median 5e-5). Another float32 evaluation
    order (a vectorised loop's remainder without FMA, another ISA) errs by the same order at the same entry,
    so an entry is adjacent within 4·|v32 − v64| (both evaluations and luckier rounding) plus a floor of 1e-3
    (20x the median error) for entries that this evaluation happened to round well.
    """
    if method == "normal":
        pairs = [(rp32.dist, rp64.dist, [1.0]), (rp32.rel / 0.01, rp64.rel / 0.01, [1.0])]
    else:
        level = [torch.maximum(rp.dist / 0.25, rp.rel * 1300) for rp in (rp32, rp64)]
        pairs = [(*level, [float(i) for i in range(2, 11)])]
    near = torch.zeros(rp64.dist.shape[2:], dtype=torch.bool)
    for v32, v64, thresholds in pairs:
        margin = 4 * (v32.double() - v64).abs().nan_to_num(0) + 1e-3
        for t in thresholds:
            near |= ((v64 - t).abs() < margin).any(1)[0]
    return near


@pytest.mark.float_sensitive
@pytest.mark.parametrize("method", ["normal", "dynamic"])
def test_fuse_scene_matches_dense_filter(small_scan, method):
    """Only pixels with depth and confidence are reprojected, views in parallel: the same cloud as filtering
    every pixel of every view in turn with the public reproject / filter / world_points."""
    rng = np.random.default_rng(0)
    views = range(8)
    depths, confs = {}, {}
    for v in views:  # noisy depth with outliers and holes, random confidence: every mask matters
        path = small_scan / "depth_est" / f"{v:08d}.pfm"
        depth = read_pfm(path)
        depth = depth * (1 + rng.normal(0, 0.003, depth.shape)) * (rng.random(depth.shape) > 0.05)
        write_pfm(path, depth.astype(np.float32))
        depths[v] = torch.from_numpy(depth.astype(np.float32))[None]
        confs[v] = rng.random(depth.shape).astype(np.float32)
    pairs = {ref: sources for ref, sources in scene_files(small_scan).pairs.items() if ref < 3}  # time
    write_pair(small_scan / "pair.txt", pairs)
    params = {"normal": {"conf": 0.3, "thres_view": 2}, "dynamic": {"photo_threshold": 0.3, "thres_view": 2}}
    filt = normal_filter if method == "normal" else dynamic_filter
    cams = {v: read_cam(small_scan / "cams" / f"{v:08d}_cam.txt") for v in views}
    dense = {}
    for ref, sources in pairs.items():
        src = [s for s, _ in sources]
        K, E = (torch.from_numpy(getattr(cams[ref], a))[None] for a in ("intrinsic", "extrinsic"))
        sK, sE = (
            torch.from_numpy(np.stack([getattr(cams[s], a) for s in src]))[None]
            for a in ("intrinsic", "extrinsic")
        )
        src_depths = torch.cat([depths[s] for s in src])[None]
        rp = reproject(depths[ref], K, E, src_depths, sK, sE)
        # Inputs with no value within float error of a threshold: confidence 0 (never reprojected, never kept
        # in either path) on the reference pixels that float rounding could flip. Source sampling does not
        # read the confidence, so this leaves every other value unchanged.
        rp64 = reproject(depths[ref].double(), K, E, src_depths.double(), sK, sE)
        near = threshold_adjacent(rp, rp64, method)
        assert near.float().mean() < 0.2  # the comparison still covers most of the view
        confs[ref][near.numpy()] = 0
        write_pfm(small_scan / "confidence" / f"{ref:08d}.pfm", confs[ref])
        dense[ref] = (rp, K, E, len(src))
    for v in views:
        if v not in pairs:
            write_pfm(small_scan / "confidence" / f"{v:08d}.pfm", confs[v])
    cloud = fuse_scene(small_scan, method, "cpu", progress=False, **params[method])

    eps = np.finfo(np.float32).eps
    start = 0
    for ref, (rp, K, E, s) in dense.items():
        keep, fused = filt(rp, depths[ref], torch.from_numpy(confs[ref])[None], **params[method])
        want = world_points(fused, K, E)[0][:, keep[0]].T.numpy()
        assert cloud.kept[ref] == len(want) > 0  # exact: no kept decision is within float error (above)
        # Error model: both paths evaluate X = E⁻¹ K⁻¹ [p, 1] d in float32 by different formulas (a composed
        # 3x4 lift in pixel_points; K⁻¹, then E⁻¹ in world_points) on a fused depth averaged over up to
        # 1 + s terms of ~10 roundings each. Each rounding errs by ≤ eps times the largest intermediate,
        # M = ‖X_cam‖ + ‖C‖ (camera-frame point and camera centre, ~10^3 mm; the world coordinates themselves
        # can be small after cancellation). Depth of computation: (1 + s) + 10 for the depth, 8 for the lift
        # in each path: |ΔX| ≤ 2·(s + 19)·eps·M.
        x_cam = backproject(fused.double(), K)[0][:, keep[0]].T.numpy()
        centre = -E[0, :3, :3].T @ E[0, :3, 3]
        bound = 2 * (s + 19) * eps * (np.linalg.norm(x_cam, axis=1) + float(centre.norm()))
        got = cloud.points[start : start + len(want)]
        assert np.all(np.abs(got - want) <= bound[:, None])
        image = read_image(small_scan / "images" / f"{ref:08d}.jpg")
        np.testing.assert_array_equal(cloud.colours[start : start + len(want)], image[keep[0].numpy()])
        start += len(want)
    assert start == len(cloud.points)


@pytest.mark.float_sensitive
def test_float64_agrees_with_float32(gt_scan):
    c32 = fuse_scene(gt_scan["folder"], "normal", "cpu", thres_view=3, progress=False)
    c64 = fuse_scene(gt_scan["folder"], "normal", "cpu", dtype=torch.float64, thres_view=3, progress=False)
    # Error model: float32 moves a pixel's consistency values by ≲ 1e-2 of a threshold where conditioning is
    # worst (taps across a depth edge: ≤ 0.07 level units of 0.25 px measured on noisy depth in
    # test_fuse_scene_matches_dense_filter), and on ground-truth depth only the occlusion-edge pixels lie near
    # a threshold: ≲ 0.2 % of a view's kept pixels (+2 for tiny views) may flip. Points: float32 coordinates
    # ~500 mm (ulp 3e-5) after ~20 roundings: median gap < 1e-4 mm. A flipped source moves a fused depth by
    # up to the views' disagreement (mm), but such pixels (≤ 0.2 %) stay above the 99th percentile, which
    # sees rounding amplified at edges only: < 1e-2 mm.
    for v, n in c64.kept.items():
        assert abs(c32.kept[v] - n) <= 0.002 * n + 2
    gap, _ = cKDTree(c64.points).query(c32.points)
    assert np.median(gap) < 1e-4 and np.percentile(gap, 99) < 1e-2


# ------------------------------------------------------------------------------------------------------------
# real MVSNet predictions (DTU scan 1, views 0–2)


@pytest.fixture
def real_scan(tmp_path):
    if not REAL.is_dir():
        pytest.skip(f"real MVSNet predictions not found ({REAL.name} in shared/real)")
    folder = tmp_path / "scan1"
    for v in range(3):
        names = {
            "_init.pfm": f"depth_est/{v:08d}.pfm",
            "_prob.pfm": f"confidence/{v:08d}.pfm",
            ".txt": f"cams/{v:08d}_cam.txt",
        }
        for suffix, dst in names.items():
            (folder / dst).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(REAL / f"{v:08d}{suffix}", folder / dst)
        write_image(folder / "images" / f"{v:08d}.jpg", read_image(REAL / f"{v:08d}.png"))
    write_pair(folder / "pair.txt", {v: [(s, 1.0) for s in range(3) if s != v] for v in range(3)})
    return folder


@pytest.mark.parametrize(
    "method, params", [("normal", {"conf": 0.5, "thres_view": 2}), ("dynamic", {"thres_view": 2})]
)
def test_real_predictions_fuse_consistently(real_scan, method, params):
    cloud = fuse_scene(real_scan, method, "cpu", progress=False, **params)
    assert all(n > 1000 for n in cloud.kept.values()), cloud.kept
    # A sample of the points seen from view 1 lands on its predicted depth.
    cam = read_cam(real_scan / "cams" / "00000001_cam.txt")
    depth = read_depth(real_scan / "depth_est" / "00000001.pfm")
    sample = cloud.points[np.random.default_rng(0).choice(len(cloud.points), 2000, replace=False)]
    X = cam.extrinsic[:3, :3] @ sample.T.astype(np.float64) + cam.extrinsic[:3, 3:]
    u, v = np.rint((cam.intrinsic @ X)[:2] / X[2]).astype(int)
    inside = (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
    assert inside.mean() > 0.9
    rel = np.abs(depth[v[inside], u[inside]] - X[2, inside]) / X[2, inside]
    assert np.median(rel) < 0.005 and (rel < 0.02).mean() > 0.9


def test_real_confidence_above_one_is_a_threshold_not_a_cap(real_scan):
    assert read_pfm(real_scan / "confidence" / "00000000.pfm").max() > 1.5
    loose = fuse_scene(real_scan, "normal", "cpu", conf=0.5, thres_view=1, progress=False)
    strict = fuse_scene(real_scan, "normal", "cpu", conf=1.5, thres_view=1, progress=False)
    assert 0 < len(strict.points) < len(loose.points)


# ------------------------------------------------------------------------------------------------------------
# PLY


def test_ply_round_trip_open3d(tmp_path):
    rng = np.random.default_rng(0)
    points = (rng.normal(size=(1000, 3)) * 300).astype(np.float32)
    colours = rng.integers(0, 256, (1000, 3), dtype=np.uint8)
    path = tmp_path / "out" / "cloud.ply"
    FusedCloud(points, colours, {0: 1000}).write(path)
    raw = path.read_bytes()
    header = raw[: raw.index(b"end_header\n") + len(b"end_header\n")].decode()
    assert "format binary_little_endian 1.0" in header and "element vertex 1000" in header
    assert "property uchar red" in header and "property float x" in header
    assert len(raw) == len(header) + 1000 * 15
    assert struct.unpack("<3f", raw[len(header) : len(header) + 12]) == tuple(points[0].tolist())
    pcd = o3d.io.read_point_cloud(str(path))
    np.testing.assert_array_equal(np.asarray(pcd.points), points.astype(np.float64))
    np.testing.assert_array_equal(np.rint(np.asarray(pcd.colors) * 255).astype(np.uint8), colours)
    assert not list(tmp_path.glob("out/.*tmp"))  # the temporary file was renamed


def test_ply_name_and_bad_input(tmp_path):
    assert ply_name("scan1") == "mvsnet001_l3.ply" and ply_name("scan114", "dtu") == "mvsnet114_l3.ply"
    assert ply_name("Family", "tnt") == "Family.ply"
    with pytest.raises(ValueError, match="scan<N>"):
        ply_name("Family", "dtu")
    with pytest.raises(ValueError, match="uint8"):
        write_ply(tmp_path / "x.ply", np.zeros((2, 3)), np.zeros((2, 3)))


# ------------------------------------------------------------------------------------------------------------
# gipuma


def read_dmb(path):
    """The gipuma .dmb reader: int32 type, height, width, channels; float32 data channel-first."""
    raw = Path(path).read_bytes()
    kind, h, w, c = struct.unpack("<4i", raw[:16])
    assert kind == 1 and len(raw) == 16 + 4 * h * w * c
    data = np.frombuffer(raw, "<f4", offset=16).reshape(c, h, w)
    return data[0] if c == 1 else data.transpose(1, 2, 0)


def test_gipuma_layout_reads_back(small_scan, tmp_path):
    folder = small_scan
    conf = np.ones_like(read_pfm(folder / "confidence" / "00000003.pfm"))
    conf[:50] = 0.1
    write_pfm(folder / "confidence" / "00000003.pfm", conf)
    work = export_gipuma(scene_files(folder), tmp_path / "gipuma", prob_threshold=0.5)

    for v in range(8):
        depth = read_depth(folder / "depth_est" / f"{v:08d}.pfm")
        if v == 3:
            depth[:50] = 0
        np.testing.assert_array_equal(read_dmb(work / f"2333__{v:08d}" / "disp.dmb"), depth)
        normals = read_dmb(work / f"2333__{v:08d}" / "normals.dmb")
        np.testing.assert_allclose(normals[depth > 0], 1 / np.sqrt(3), rtol=1e-6)
        assert not normals[depth == 0].any()
        cam = read_cam(folder / "cams" / f"{v:08d}_cam.txt")
        P = np.loadtxt(work / "cams" / f"{v:08d}.jpg.P")
        np.testing.assert_allclose(P, cam.intrinsic @ cam.extrinsic[:3], rtol=1e-15)
        image = f"images/{v:08d}.jpg"
        assert (work / image).read_bytes() == (folder / image).read_bytes()


def test_gipuma_runs_configured_fusibile(gt_scan, tmp_path, monkeypatch):
    """A stand-in executable records its arguments and writes fusibile's output file."""
    fake = tmp_path / "fusibile"
    fake.write_text(
        f"#!{sys.executable}\nimport sys, pathlib\n"
        "work = pathlib.Path(sys.argv[2])\n"
        "(work / 'args.txt').write_text('\\n'.join(sys.argv[1:]))\n"
        "out = work / 'consistencyCheck-20240101-000000'\n"
        "out.mkdir()\n(out / 'final3d_model.ply').write_text('ply')\n"
    )
    fake.chmod(0o755)
    out = tmp_path / "fused" / "mvsnet001_l3.ply"
    work = tmp_path / "gipuma"
    gipuma_fuse(gt_scan["folder"], out, fusibile=fake, disp_thresh=0.09, num_consistent=2.0, work_dir=work)
    assert out.read_text() == "ply"
    args = (work / "args.txt").read_text().split("\n")
    assert args == fusibile_command(fake, work, disp_thresh=0.09, num_consistent=2)[1:]
    assert args[-2:] == ["--disp_thresh=0.09", "--num_consistent=2"] and args[1].endswith("/")
    assert "--normal_thresh=360" in args and "--depth_min=0.001" in args

    monkeypatch.delenv(FUSIBILE_ENV, raising=False)
    with pytest.raises(FileNotFoundError, match="fusibile executable"):
        gipuma_fuse(gt_scan["folder"], out)
    with pytest.raises(FileNotFoundError, match="not found"):
        gipuma_fuse(gt_scan["folder"], out, fusibile=tmp_path / "missing")


# ------------------------------------------------------------------------------------------------------------
# command line and bad input


@pytest.fixture
def small_scan(gt_scan, tmp_path):
    folder = tmp_path / "scan1"
    shutil.copytree(gt_scan["folder"], folder)
    return folder


def test_cli_writes_the_cloud(small_scan, tmp_path, capsys, monkeypatch):
    out = tmp_path / "cli.ply"
    cli(
        [
            str(small_scan),
            "--method",
            "normal",
            "--out",
            str(out),
            "--conf",
            "0.5",
            "--thres-view",
            "3",
            "--device",
            "cpu",
            "--quiet",
        ]
    )
    cloud = fuse_scene(small_scan, "normal", "cpu", conf=0.5, thres_view=3, progress=False)
    assert len(o3d.io.read_point_cloud(str(out)).points) == len(cloud.points) > 0
    assert f"{len(cloud.points)} points" in capsys.readouterr().out

    cli([str(small_scan), "--method", "dynamic", "--device", "cpu", "--quiet"])  # default name and folder
    assert (small_scan.parent / "dynamic_fusion" / "mvsnet001_l3.ply").is_file()

    monkeypatch.delenv(FUSIBILE_ENV, raising=False)
    with pytest.raises(SystemExit) as exit_info:
        cli([str(small_scan), "--method", "gipuma"])
    assert exit_info.value.code == 1 and "fusibile" in capsys.readouterr().err


def test_missing_depth_file_is_named(small_scan):
    (small_scan / "depth_est" / "00000005.pfm").unlink()
    with pytest.raises(FileNotFoundError, match=r"depth_est/00000005\.pfm: missing; view 5 .*pair\.txt"):
        fuse_scene(small_scan, progress=False)


def test_pair_id_without_files_is_named(small_scan):
    pairs = {v: [(s, 1.0) for s in range(8) if s != v] for v in range(8)}
    pairs[2].append((42, 1.0))
    write_pair(small_scan / "pair.txt", pairs)
    msg = r"depth_est/00000042\.pfm: missing; view 42 is a source of reference view 2 in .*pair\.txt"
    with pytest.raises(FileNotFoundError, match=msg):
        fuse_scene(small_scan, progress=False)


def test_mismatched_sizes_are_named(small_scan):
    write_pfm(small_scan / "confidence" / "00000004.pfm", np.ones((150, 200), np.float32))
    with pytest.raises(MVSFormatError, match=r"confidence/00000004\.pfm: the confidence map is 200x150"):
        fuse_scene(small_scan, progress=False)
    write_pfm(small_scan / "depth_est" / "00000006.pfm", np.ones((150, 200), np.float32))
    with pytest.raises(MVSFormatError, match=r"depth_est/00000006\.pfm: the depth map is 200x150"):
        fuse_scene(small_scan, progress=False)


def test_unknown_method_and_parameter(small_scan):
    with pytest.raises(ValueError, match="unknown fusion method 'gipuma'"):
        fuse_scene(small_scan, "gipuma")
    with pytest.raises(TypeError, match="unknown parameter.*photo_threshold"):
        fuse_scene(small_scan, "normal", photo_threshold=0.3)
