"""GC penalty against a naive float64 loop of the paper's Alg. 1/2 on ray-cast scenes, and known geometry."""

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

import gcmvs.consistency as consistency
from conftest import look_at
from gcmvs.consistency import GCPenalty, gc_penalty, inconsistency_count
from gcmvs.geometry import scale_intrinsics

CONF = Path(__file__).resolve().parents[1] / "conf"
STAGE_THRESH = [(1.0, 0.01), (0.5, 0.005), (0.25, 0.0025)]
cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")

# ------------------------------------------------------------------------------------------------------------
# scenes: a slanted background plane and axis-aligned boxes, ray cast exactly (z-depth and a surface id)

BOXES = [((-1.5, -1.0, 9.0), (1.5, 1.0, 11.0)), ((1.0, -2.0, 7.0), (3.0, -0.5, 8.0))]


def render(K, E, h, w, boxes):
    """z-depth (0 where no surface) and surface id per pixel: plane n·X = 14 (id 0), then box faces."""
    R, t = E[:3, :3], E[:3, 3]
    origin = -R.T @ t
    y, x = np.mgrid[0:h, 0:w].astype(float)
    rays = R.T @ (np.linalg.inv(K) @ np.stack([x.ravel(), y.ravel(), np.ones(h * w)]))  # camera z = 1
    n = np.array([-0.15, 0.1, 1.0])
    t_plane = (14.0 - n @ origin) / (n @ rays)
    depth, sid = np.where(t_plane > 0, t_plane, np.inf), np.zeros(h * w, int)
    for i, (lo, hi) in enumerate(boxes):
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (np.asarray(lo)[:, None] - origin[:, None]) / rays
            t2 = (np.asarray(hi)[:, None] - origin[:, None]) / rays
        t_in, t_out = np.minimum(t1, t2).max(0), np.maximum(t1, t2).min(0)
        hit = (t_out >= t_in) & (t_in > 0) & (t_in < depth)
        depth = np.where(hit, t_in, depth)
        sid = np.where(hit, 1 + 3 * i + np.minimum(t1, t2).argmax(0), sid)
    return np.where(np.isfinite(depth), depth, 0.0).reshape(h, w), sid.reshape(h, w)


def make_scene(seed, b=2, m=4, h=48, w=64, boxes=BOXES, holes=True):
    """Per sample: one K, m + 1 cameras around the scene; GT depth per view, hole patches in the sources."""
    rng = np.random.default_rng(seed)
    K, E, D, ids = (np.zeros((b, m + 1, *s)) for s in ((3, 3), (4, 4), (h, w), (h, w)))
    for i in range(b):
        f = w * rng.uniform(0.9, 1.2)
        k = np.array(
            [
                [f, 0, (w - 1) / 2 + rng.uniform(-2, 2)],
                [0, f * rng.uniform(0.98, 1.02), (h - 1) / 2],
                [0, 0, 1],
            ]
        )
        for v in range(m + 1):
            centre = rng.uniform([-1.5, -1.5, -0.5], [1.5, 1.5, 0.5])
            K[i, v], E[i, v] = k, look_at(centre, np.array([0, 0, 10.0]) + rng.uniform(-0.5, 0.5, 3))
            D[i, v], ids[i, v] = render(K[i, v], E[i, v], h, w, boxes)
            if holes and v > 0:
                cy, cx = rng.integers(0, h), rng.integers(0, w)
                D[i, v, max(cy - 3, 0) : cy + 3, max(cx - 4, 0) : cx + 4] = 0
    return {"K": K, "E": E, "D": D, "ids": ids}


def args_of(scene, depth=None, dtype=torch.float64, device="cpu"):
    t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)  # noqa: E731
    K, E, D = scene["K"], scene["E"], scene["D"]
    return (
        t(D[:, 0] if depth is None else depth),
        t(K[:, 0]),
        t(E[:, 0]),
        t(D[:, 1:]),
        t(K[:, 1:]),
        t(E[:, 1:]),
    )


# ------------------------------------------------------------------------------------------------------------
# naive reference: the paper's Alg. 1/2 step by step, float64, loops over b and m


def bilinear(img, u, v):
    """cv2.remap(INTER_LINEAR, BORDER_CONSTANT=0) semantics in float64; non-finite coordinates sample 0."""
    h, w = img.shape
    u = np.where(np.isfinite(u), u, -10.0).clip(-10, w + 10)
    v = np.where(np.isfinite(v), v, -10.0).clip(-10, h + 10)
    x0, y0 = np.floor(u), np.floor(v)
    out = np.zeros_like(u)
    for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        xi, yi = x0 + dx, y0 + dy
        wt = (1 - np.abs(u - xi)) * (1 - np.abs(v - yi))
        ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        out[ok] += wt[ok] * img[yi[ok].astype(int), xi[ok].astype(int)]
    return out


def remap(img, u, v):
    """The reference's sampler: cv2.remap on float32 maps (1/32-pixel fixed point)."""
    h, w = img.shape
    maps = [
        np.where(np.isfinite(a), a, -10.0).clip(-10, n + 10).astype(np.float32) for a, n in ((u, w), (v, h))
    ]
    return cv2.remap(
        img.astype(np.float32), *maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    ).astype(np.float64)


def naive(
    depth, K, E, srcd, Ks, Es, pixel_thresh, depth_thresh, sampler=bilinear, count_invalid=True, gaps=None
):
    """Returns (count, judged views) [B, H, W]; count_invalid=False keeps views landing on valid GT only.
    ``gaps``: a list that receives the distances of PDE and RDD to their thresholds, ``[B, M, H, W]`` each."""
    B, M, H, W = srcd.shape
    count, judged = np.zeros((B, H * W)), np.zeros((B, H * W))
    y, x = np.mgrid[0:H, 0:W].astype(float)
    pix = np.stack([x.ravel(), y.ravel(), np.ones(H * W)])
    for b in range(B):
        d = depth[b].ravel()
        X_ref = np.linalg.inv(K[b]) @ (pix * d)
        for j in range(M):
            X_src = (Es[b, j] @ np.linalg.inv(E[b]) @ np.vstack([X_ref, np.ones(H * W)]))[:3]
            q = Ks[b, j] @ X_src
            with np.errstate(divide="ignore", invalid="ignore"):
                u, v = q[0] / q[2], q[1] / q[2]
            d_s = sampler(srcd[b, j], u.reshape(H, W), v.reshape(H, W)).ravel()
            X2_src = np.linalg.inv(Ks[b, j]) @ (np.stack([u, v, np.ones(H * W)]) * d_s)
            X2_ref = (E[b] @ np.linalg.inv(Es[b, j]) @ np.vstack([X2_src, np.ones(H * W)]))[:3]
            with np.errstate(divide="ignore", invalid="ignore"):
                p2 = (K[b] @ X2_ref)[:2] / X2_ref[2]
                pde = np.sqrt(((p2 - pix[:2]) ** 2).sum(0))
                rdd = np.abs(X2_ref[2] - d) / d
            inconsistent = (pde > pixel_thresh) | (rdd > depth_thresh)
            if gaps is not None:
                gaps.append(
                    (np.abs(pde - pixel_thresh).reshape(H, W), np.abs(rdd - depth_thresh).reshape(H, W))
                )
            view = np.ones(H * W, bool)
            if not count_invalid:
                valid = sampler((srcd[b, j] > 0).astype(float), u.reshape(H, W), v.reshape(H, W)).ravel()
                view = (valid > 1 - 1e-4) & (X_src[2] > 1e-6)
            count[b] += inconsistent & view
            judged[b] += view
        count[b][d <= 0], judged[b][d <= 0] = M, M
    if gaps is not None:
        gaps[:] = [np.stack([g[k] for g in gaps]).reshape(B, M, H, W) for k in (0, 1)]
    return count.reshape(B, H, W), judged.reshape(B, H, W)


def naive_of(scene, depth=None, **kw):
    K, E, D = scene["K"], scene["E"], scene["D"]
    return naive(D[:, 0] if depth is None else depth, K[:, 0], E[:, 0], D[:, 1:], K[:, 1:], E[:, 1:], **kw)


def visible_in_all_sources(scene):
    """Reference pixels whose GT point projects into every source, all four bilinear taps on its surface."""
    K, E, D, ids = scene["K"], scene["E"], scene["D"], scene["ids"]
    B, V, H, W = D.shape
    y, x = np.mgrid[0:H, 0:W].astype(float)
    pix = np.stack([x.ravel(), y.ravel(), np.ones(H * W)])
    out = np.ones((B, H * W), bool)
    for b in range(B):
        X = np.linalg.inv(K[b, 0]) @ (pix * D[b, 0].ravel())
        for j in range(1, V):
            q = K[b, j] @ (E[b, j] @ np.linalg.inv(E[b, 0]) @ np.vstack([X, np.ones(H * W)]))[:3]
            u, v = q[0] / q[2], q[1] / q[2]
            ok = (q[2] > 0) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
            x0, y0 = np.floor(u.clip(0, W - 1)).astype(int), np.floor(v.clip(0, H - 1)).astype(int)
            for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
                xi, yi = np.minimum(x0 + dx, W - 1), np.minimum(y0 + dy, H - 1)
                ok &= (ids[b, j, yi, xi] == ids[b, 0].ravel()) & (D[b, j, yi, xi] > 0)
            out[b] &= ok
        out[b] &= D[b, 0].ravel() > 0
    return out.reshape(B, H, W)


def noisy_estimate(scene, seed, rel=0.004):
    rng = np.random.default_rng(seed)
    return scene["D"][:, 0] * (1 + rel * rng.standard_normal(scene["D"][:, 0].shape))


# ------------------------------------------------------------------------------------------------------------
# against the naive loop


@pytest.mark.float_sensitive
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("thresh", [*STAGE_THRESH, (0.5, 1e3), (1e3, 0.005)])  # + PDE only, RDD only
def test_matches_naive_loop_on_random_scenes(thresh, dtype):
    scene = make_scene(seed=1)
    est = noisy_estimate(scene, seed=2)
    gaps = []
    want, _ = naive_of(scene, est, pixel_thresh=thresh[0], depth_thresh=thresh[1], gaps=gaps)
    got, views = inconsistency_count(
        *args_of(scene, est, dtype), pixel_thresh=thresh[0], depth_thresh=thresh[1]
    )
    assert got.dtype == views.dtype == dtype and (views == 4).all()
    near = threshold_adjacent(gaps, dtype)
    assert not near.any() if dtype == torch.float64 else near.mean() < 0.01
    assert np.array_equal(got.numpy()[~near], want[~near])  # float64: exact on every pixel
    assert 0.1 < ((want > 0) & (want < 4)).mean()  # a mix of counts, not a trivial scene


def threshold_adjacent(gaps, dtype) -> np.ndarray:
    """``[B, H, W]`` pixels with a view whose PDE or RDD (``naive(gaps=…)``) is within float error of its
    threshold, where two correct evaluations may decide differently.

    Error model: PDE is a difference of pixel coordinates ≤ 64 px after ~20 roundings, RDD a relative depth
    difference after as many: float32 (eps ≈ 1.19e-7) errs by ~20·eps·64 ≈ 1.5e-4 px and 20·eps ≈ 2.4e-6, so
    margins 1e-3 px and 1e-5 (~6x, for bilinear taps across a depth edge); float64 (eps ≈ 2.2e-16) by ~3e-13
    px and ~4e-15, so 1e-9 for both is far above its error and far below any gap these scenes have.
    """
    pde, rdd = (1e-9, 1e-9) if dtype == torch.float64 else (1e-3, 1e-5)
    return ((gaps[0] < pde) | (gaps[1] < rdd)).any(1)


@pytest.mark.float_sensitive
def test_matches_reference_cv2_remap_sampling():
    scene = make_scene(seed=3)
    est = noisy_estimate(scene, seed=4)
    for pt, dt in STAGE_THRESH:
        gaps = []
        want, _ = naive_of(scene, est, pixel_thresh=pt, depth_thresh=dt, sampler=remap, gaps=gaps)
        exact, _ = naive_of(scene, est, pixel_thresh=pt, depth_thresh=dt)
        got = gc_penalty(*args_of(scene, est, torch.float32), pixel_thresh=pt, depth_thresh=dt)
        # We sample exactly; cv2 quantises the sample position to 1/32 px. A pixel may differ only where that
        # quantisation changes the float64 decision (remap vs exact bilinear) or float32 error can reach a
        # threshold (none of either in this scene today, but both are legitimate).
        free = (want == exact) & ~threshold_adjacent(gaps, torch.float32)
        assert free.mean() > 0.99
        assert np.array_equal(got.numpy()[free], 1 + want[free] / 4)


@pytest.mark.float_sensitive
def test_float32_agrees_with_float64():
    scene = make_scene(seed=5, b=1, m=6)
    est = noisy_estimate(scene, seed=6)
    for pt, dt in STAGE_THRESH:
        gaps = []
        naive_of(scene, est, pixel_thresh=pt, depth_thresh=dt, gaps=gaps)
        p64 = gc_penalty(*args_of(scene, est), pixel_thresh=pt, depth_thresh=dt)
        p32 = gc_penalty(*args_of(scene, est, torch.float32), pixel_thresh=pt, depth_thresh=dt)
        assert p64.dtype == torch.float64 and p32.dtype == torch.float32
        # ξp = 1 + count/6: the same count gives values within 2 float32 roundings of ~2 (≤ 5e-7); a count
        # may differ only at a pixel within float32 error of a threshold.
        free = ~threshold_adjacent(gaps, torch.float32)
        assert free.mean() > 0.95  # 6 views per pixel: ~1.3 % have one near a threshold
        assert ((p32.double() - p64).abs() < 1e-6).numpy()[free].all()


@pytest.mark.parametrize("m", [1, 10])
def test_one_and_ten_source_views(m):
    scene = make_scene(seed=7, b=1, m=m, h=32, w=40)
    est = noisy_estimate(scene, seed=8)
    gaps = []
    want, _ = naive_of(scene, est, pixel_thresh=0.5, depth_thresh=0.005, gaps=gaps)
    got = gc_penalty(*args_of(scene, est), pixel_thresh=0.5, depth_thresh=0.005)
    # exact counts in float64: no (pixel, view) value within float64 error of a threshold (asserted); the
    # 1e-12 is 1 + count/M rounded in two orders
    assert not threshold_adjacent(gaps, torch.float64).any()
    torch.testing.assert_close(got, torch.from_numpy(1 + want / m), rtol=0, atol=1e-12)
    assert len(torch.unique(got)) > (1 if m == 1 else 5)  # steps of 1/M are used


def test_count_invalid_false_skips_views_off_valid_ground_truth():
    scene = make_scene(seed=9)
    est = noisy_estimate(scene, seed=10)
    want, want_views = naive_of(scene, est, pixel_thresh=1.0, depth_thresh=0.01, count_invalid=False)
    got, views = inconsistency_count(
        *args_of(scene, est), pixel_thresh=1.0, depth_thresh=0.01, count_invalid=False
    )
    assert (got.numpy() == want).mean() >= 0.999 and (views.numpy() == want_views).mean() >= 0.999
    assert (views < 4).double().mean() > 0.1  # holes and borders leave views out
    p_skip = gc_penalty(*args_of(scene, est), pixel_thresh=1.0, depth_thresh=0.01, count_invalid=False)
    p_count = gc_penalty(*args_of(scene, est), pixel_thresh=1.0, depth_thresh=0.01)
    assert (p_skip <= p_count).all() and (p_skip < p_count).any()
    torch.testing.assert_close(p_skip, 1 + got / 4)  # the denominator stays M


def test_row_bands_do_not_change_the_result(monkeypatch):
    scene = make_scene(seed=11)
    est = noisy_estimate(scene, seed=12)
    kw = {"pixel_thresh": 0.5, "depth_thresh": 1e3, "count_invalid": False}  # PDE decides: row terms matter
    whole = inconsistency_count(*args_of(scene, est), **kw)
    monkeypatch.setattr(consistency, "_CHUNK", 1)  # one row per band
    rows = inconsistency_count(*args_of(scene, est), **kw)
    for a, b in zip(whole, rows, strict=True):  # exact: the same float64 arithmetic per pixel, banded or not
        torch.testing.assert_close(a, b, rtol=0, atol=0)


# ------------------------------------------------------------------------------------------------------------
# known geometry


def test_own_ground_truth_is_consistent_where_every_source_sees_it():
    scene = make_scene(seed=13, holes=False)
    vis = torch.from_numpy(visible_in_all_sources(scene))
    assert vis.double().mean() > 0.3
    for pt, dt in STAGE_THRESH:
        for dtype in (torch.float64, torch.float32):
            p = gc_penalty(*args_of(scene, dtype=dtype), pixel_thresh=pt, depth_thresh=dt)
            assert (p[vis] == 1).all()


def test_depth_scaled_by_five_percent_gets_max_penalty():
    plane = make_scene(seed=14, boxes=[], holes=False)
    boxes = make_scene(seed=14)
    for pt, dt in STAGE_THRESH:
        for max_penalty in (2.0, 3.0):
            p = gc_penalty(
                *args_of(plane, 1.05 * plane["D"][:, 0]),
                pixel_thresh=pt,
                depth_thresh=dt,
                max_penalty=max_penalty,
            )
            assert (p == max_penalty).all()  # off-surface everywhere; unseen views count too
            p = gc_penalty(
                *args_of(boxes, 1.05 * boxes["D"][:, 0]),
                pixel_thresh=pt,
                depth_thresh=dt,
                max_penalty=max_penalty,
            )
            assert (p == max_penalty).double().mean() > 0.99


def strictness_case(dtype):
    """E_ref = I, source shifted by 0.5 along x, f = 16, W - 1 = 64, H - 1 = 32 (all exact in binary).

    Reference depth 4 projects to x + 2 in the source; its GT depth there is 8, which reprojects to x + 1 at
    depth 8: PDE = 1 and RDD = 1 exactly.
    """
    h, w = 33, 65
    K = torch.tensor([[16.0, 0, 32], [0, 16, 16], [0, 0, 1]], dtype=dtype)
    E_src = torch.eye(4, dtype=dtype)
    E_src[0, 3] = 0.5
    depth = torch.full((1, h, w), 4.0, dtype=dtype)
    return (
        depth,
        K[None],
        torch.eye(4, dtype=dtype)[None],
        torch.full((1, 1, h, w), 8.0, dtype=dtype),
        K[None, None],
        E_src[None, None],
    )


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_thresholds_are_strict(dtype):
    args = strictness_case(dtype)
    inside = (slice(None), slice(None), slice(0, 63))  # x + 2 still in the source image
    np_args = [a.double().numpy() for a in args]
    for pt, dt, want in [(1.0, 1.5, 0), (0.999, 1.5, 1), (2.0, 1.0, 0), (2.0, 0.999, 1), (1.0, 1.0, 0)]:
        count, _ = inconsistency_count(*args, pixel_thresh=pt, depth_thresh=dt)
        assert (count[inside] == want).all(), (pt, dt)
        ref, _ = naive(*np_args, pixel_thresh=pt, depth_thresh=dt)
        assert (ref[inside] == want).all()  # the naive loop agrees on the exact boundary
        assert (count[..., 63:] == 1).all()  # landing outside the source counts


def test_penalty_range_max2_vs_max3():
    scene = make_scene(seed=15)
    est = noisy_estimate(scene, seed=16)
    p2 = gc_penalty(*args_of(scene, est), pixel_thresh=0.5, depth_thresh=0.005)
    p3 = gc_penalty(*args_of(scene, est), pixel_thresh=0.5, depth_thresh=0.005, max_penalty=3.0)
    torch.testing.assert_close(p3 - 1, 2 * (p2 - 1), rtol=0, atol=1e-12)
    assert p2.min() >= 1 and p2.max() <= 2 and p3.max() <= 3 and (p3 == 3).any()
    assert set(torch.unique(p3).tolist()) <= {1.0, 1.5, 2.0, 2.5, 3.0}


def test_batch_samples_are_independent():
    scene = make_scene(seed=17, b=3)
    est = noisy_estimate(scene, seed=18)
    together = gc_penalty(*args_of(scene, est), pixel_thresh=0.5, depth_thresh=0.005)
    for i in range(3):
        one = {k: v[i : i + 1] for k, v in scene.items()}
        alone = gc_penalty(*args_of(one, est[i : i + 1]), pixel_thresh=0.5, depth_thresh=0.005)
        # exact: float64, and a batch of 3 or 1 at most reorders a 4-term product (≲ 1e-15 relative), far
        # inside the ≥ 1e-9 gap such scenes keep to every threshold (test_matches_naive_loop_on_random_scenes)
        torch.testing.assert_close(together[i : i + 1], alone, rtol=0, atol=0)
    assert not torch.equal(together[0], together[1])


def test_degenerate_depths_give_finite_max_penalty():
    scene = make_scene(seed=19)
    est = noisy_estimate(scene, seed=20)
    est[0, :5] = 0
    est[0, 5:10] = -3
    est[1, :, :4] = 1e-12
    for dtype in (torch.float64, torch.float32):
        for count_invalid in (True, False):
            p = gc_penalty(
                *args_of(scene, est, dtype), pixel_thresh=1.0, depth_thresh=0.01, count_invalid=count_invalid
            )
            assert torch.isfinite(p).all()
            assert (p[0, :10] == 2).all()  # depth <= 0: inconsistent in every view
    # a source camera looking away: every point is behind it
    away = {k: v.copy() for k, v in scene.items()}
    away["E"][:, 1:, :3] *= np.array([-1.0, 1.0, -1.0])[:, None]  # same centre, turned by 180°
    p = gc_penalty(*args_of(away), pixel_thresh=1.0, depth_thresh=0.01)
    assert (p == 2).all()
    p = gc_penalty(*args_of(away), pixel_thresh=1.0, depth_thresh=0.01, count_invalid=False)
    assert (p == 1).all()


def test_no_gradient_and_inputs_untouched():
    args = list(args_of(make_scene(seed=21, b=1, m=2, h=16, w=20)))
    args[0] = args[0].clone().requires_grad_(True)
    copies = [a.detach().clone() for a in args]
    p = gc_penalty(*args, pixel_thresh=1.0, depth_thresh=0.01)
    assert not p.requires_grad
    for a, c in zip(args, copies, strict=True):
        assert torch.equal(a.detach(), c)


def test_bad_input_is_rejected_with_the_argument_name():
    args = list(args_of(make_scene(seed=22, b=1, m=2, h=16, w=20)))
    for i, name in [(1, "intrinsics"), (2, "extrinsics"), (4, "src_intrinsics"), (5, "src_extrinsics")]:
        bad = args.copy()
        bad[i] = bad[i][..., :2]
        with pytest.raises(ValueError, match=name):
            gc_penalty(*bad, pixel_thresh=1.0, depth_thresh=0.01)
    bad = args.copy()
    bad[3] = bad[3][..., :-1]
    with pytest.raises(ValueError, match="src_depths"):
        gc_penalty(*bad, pixel_thresh=1.0, depth_thresh=0.01)


@cuda
def test_cuda_matches_cpu():
    scene = make_scene(seed=23)
    est = noisy_estimate(scene, seed=24)
    for count_invalid in (True, False):
        for pt, dt in STAGE_THRESH:
            kw = {"pixel_thresh": pt, "depth_thresh": dt, "count_invalid": count_invalid}
            cpu = gc_penalty(*args_of(scene, est, torch.float32), **kw)
            gpu_args = args_of(scene, est, torch.float32, "cuda")
            torch.cuda.synchronize()
            torch.cuda.set_sync_debug_mode("error")  # any host synchronisation inside the penalty raises
            try:
                gpu = gc_penalty(*gpu_args, **kw)
            finally:
                torch.cuda.set_sync_debug_mode("default")
            assert gpu.device.type == "cuda"
            assert (gpu.cpu() == cpu).double().mean() >= 0.999


# ------------------------------------------------------------------------------------------------------------
# the configurable wrapper


def stage_batch(scene, est_full):
    """A conventions-style batch from a full-resolution scene: strided stage maps, K at full resolution."""
    batch = {
        "intrinsics": torch.from_numpy(scene["K"]),
        "extrinsics": torch.from_numpy(scene["E"]),
        "src_depths": {},
        "mask": {},
        "depth": {},
    }
    for k, stride in enumerate((4, 2, 1)):
        stage = f"stage{k + 1}"
        gt = torch.from_numpy(scene["D"][:, :, ::stride, ::stride].copy())
        batch["src_depths"][stage], batch["depth"][stage], batch["mask"][stage] = (
            gt[:, 1:],
            gt[:, 0],
            gt[:, 0] > 0,
        )
    est = {f"stage{k + 1}": torch.from_numpy(est_full[:, ::s, ::s].copy()) for k, s in enumerate((4, 2, 1))}
    return batch, est


def test_wrapper_scales_intrinsics_per_stage_and_uses_the_first_m_views():
    scene = make_scene(seed=25, m=5, h=64, w=80)
    batch, est = stage_batch(scene, noisy_estimate(scene, seed=26))
    gc = GCPenalty(num_gc_views=3, max_penalty=3.0)
    for k, (stage, scale) in enumerate(zip(("stage1", "stage2", "stage3"), (0.25, 0.5, 1.0), strict=True)):
        penalty, stats = gc(stage, est[stage], batch)
        K = scale_intrinsics(batch["intrinsics"], scale)
        E = batch["extrinsics"]
        want = gc_penalty(
            est[stage],
            K[:, 0],
            E[:, 0],
            batch["src_depths"][stage][:, :3],
            K[:, 1:4],
            E[:, 1:4],
            pixel_thresh=STAGE_THRESH[k][0],
            depth_thresh=STAGE_THRESH[k][1],
            max_penalty=3.0,
        )
        torch.testing.assert_close(penalty, want, rtol=0, atol=0)
        mask = batch["mask"][stage]
        assert stats["mean_penalty"].ndim == 0 and stats["inconsistent_frac"].ndim == 0
        torch.testing.assert_close(stats["mean_penalty"], penalty[mask].mean())
        torch.testing.assert_close(stats["inconsistent_frac"], ((penalty[mask] - 1) / 2).mean())
    # the stage maps see the same scene: GT depth is mostly consistent at every stage
    for stage in ("stage1", "stage2", "stage3"):
        _, stats = gc(stage, batch["depth"][stage], batch)
        assert stats["inconsistent_frac"] < 0.5


def test_wrapper_stats_with_count_invalid_false_and_empty_mask():
    scene = make_scene(seed=27, h=32, w=40)
    batch, est = stage_batch(scene, noisy_estimate(scene, seed=28))
    gc = GCPenalty(num_gc_views=4, count_invalid=False)
    penalty, stats = gc("stage3", est["stage3"], batch)
    count, views = inconsistency_count(
        *args_of(scene, est["stage3"].numpy()), pixel_thresh=0.25, depth_thresh=0.0025, count_invalid=False
    )
    mask = batch["mask"]["stage3"]
    torch.testing.assert_close(stats["inconsistent_frac"], count[mask].sum() / views[mask].sum())
    batch["mask"]["stage3"] = torch.zeros_like(mask)
    _, stats = gc("stage3", est["stage3"], batch)
    assert stats["mean_penalty"].item() == 1 and stats["inconsistent_frac"].item() == 0


def test_wrapper_disabled_and_errors():
    scene = make_scene(seed=29, b=1, m=2, h=16, w=20)
    batch, est = stage_batch(scene, scene["D"][:, 0])
    penalty, stats = GCPenalty(num_gc_views=2, enabled=False)("stage2", est["stage2"], batch)
    assert torch.equal(penalty, torch.ones_like(est["stage2"])) and stats == {}
    with pytest.raises(KeyError, match="stage4"):
        GCPenalty(num_gc_views=2)("stage4", est["stage3"], batch)
    with pytest.raises(ValueError, match="num_gc_views=3"):
        GCPenalty(num_gc_views=3)("stage3", est["stage3"], batch)
    with pytest.raises(ValueError, match="one value per stage"):
        GCPenalty(pixel_thresh=[1.0, 0.5], depth_thresh=[0.01])
    with pytest.raises(ValueError, match="max_penalty"):
        GCPenalty(max_penalty=0.5)


@pytest.mark.parametrize(
    ("name", "max_penalty", "enabled"), [("default", 2.0, True), ("max3", 3.0, True), ("off", 2.0, False)]
)
def test_hydra_configs_instantiate(name, max_penalty, enabled):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(overrides=[f"+gc={name}"])
    gc = instantiate(cfg.gc)
    assert isinstance(gc, GCPenalty)
    assert (gc.num_gc_views, gc.pixel_thresh, gc.depth_thresh) == (8, (1.0, 0.5, 0.25), (0.01, 0.005, 0.0025))
    assert (gc.max_penalty, gc.enabled, gc.count_invalid) == (max_penalty, enabled, True)


def test_synthetic_dtu_training_set(tmp_path):
    """The synthetic generator's DTU files, read back by the loader: GT depth is consistent where seen."""
    from torch.utils.data import default_collate

    from gcmvs.data.datasets import DTUTrainDataset
    from gcmvs.data.synthetic import generate

    generate("dtu", tmp_path, scenes=1, views=6, height=64, width=80, seed=0, progress=False)
    ds = DTUTrainDataset(tmp_path, [1], num_views_net=3, num_gc_views=4, lights=[3], num_depth=48)
    batch = default_collate([ds[0], ds[3]])
    gc = GCPenalty(num_gc_views=4)
    scale = {"stage1": 0.25, "stage2": 0.5, "stage3": 1.0}
    for k, stage in enumerate(scale):
        gt = batch["depth"][stage]
        _, good = gc(stage, gt, batch)
        _, bad = gc(stage, 1.05 * gt, batch)
        assert good["inconsistent_frac"] < 0.5 and bad["inconsistent_frac"] > 0.95
        K = scale_intrinsics(batch["intrinsics"], scale[stage]).double().numpy()
        E = batch["extrinsics"].double().numpy()
        src = batch["src_depths"][stage].double().numpy()
        want, _ = naive(gt.double().numpy(), K[:, 0], E[:, 0], src, K[:, 1:5], E[:, 1:5], *STAGE_THRESH[k])
        got, _ = inconsistency_count(
            gt,
            *(torch.from_numpy(a).float() for a in (K[:, 0], E[:, 0])),
            batch["src_depths"][stage],
            *(torch.from_numpy(a).float() for a in (K[:, 1:5], E[:, 1:5])),
            pixel_thresh=STAGE_THRESH[k][0],
            depth_thresh=STAGE_THRESH[k][1],
        )
        assert (got.numpy() == want).mean() >= 0.999


def test_docs_formula_matches_reference_weights():
    """ξp = 1 + S/c with c = M ([1, 2]) or M/2 ([1, 3]), the reference's two avg_weight_gap modes."""
    scene = make_scene(seed=30, b=1, m=8, h=24, w=32)
    count, _ = inconsistency_count(*args_of(scene), pixel_thresh=1.0, depth_thresh=0.01)
    for max_penalty, c in ((2.0, 8), (3.0, 4)):
        p = gc_penalty(*args_of(scene), pixel_thresh=1.0, depth_thresh=0.01, max_penalty=max_penalty)
        assert torch.equal(p, 1 + count / c)
    assert (count > 0).any() and (count < 8).any()
