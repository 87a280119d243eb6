"""Correlation cost volume, view-weight aggregation and PixelwiseNet against naive loops.

Float comparisons (error model): each float32 comparison states its own; the PixelwiseNet ones
compare the same arithmetic (``assert_close`` float32 defaults, rtol 1.3e-6, atol 1e-5)."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from gcmvs.geometry import homography_warp
from gcmvs.models.cost_volume import (
    PixelwiseNet,
    aggregate_views,
    correlation,
    source_similarities,
    upsample_view_weights,
)


def naive_correlation(ref, warped):
    """Float64 loops over views and channels: sim[b, s] = (1/C) Σ_c warped[b, s, c] · ref[b, c]."""
    b, s, c, d, h, w = warped.shape
    out = torch.zeros(b, s, d, h, w, dtype=torch.float64)
    for i in range(s):
        for ch in range(c):
            out[:, i] += warped[:, i, ch].double() * ref[:, ch, None].double()
    return out / c


@pytest.mark.float_sensitive
def test_correlation_matches_channel_loop():
    torch.manual_seed(0)
    ref, warped = torch.randn(2, 8, 5, 6), torch.randn(2, 3, 8, 4, 5, 6)
    got = correlation(ref, warped)
    assert got.shape == (2, 3, 4, 5, 6)
    # Error model: a float32 mean of c = 8 products against float64: ≤ c·eps·mean|w·r| ≈ 8·1.19e-7·0.64
    # ≈ 6e-7 even with every rounding one way ≤ atol 1e-6.
    torch.testing.assert_close(got.double(), naive_correlation(ref, warped), rtol=1e-5, atol=1e-6)


@pytest.mark.float_sensitive
def test_aggregate_views_matches_view_loop():
    torch.manual_seed(1)
    sims, weights = torch.randn(2, 3, 4, 5, 6), torch.rand(2, 3, 5, 6)
    num = torch.zeros(2, 4, 5, 6, dtype=torch.float64)
    den = torch.zeros(2, 1, 5, 6, dtype=torch.float64)
    for i in range(3):
        num += weights[:, i, None].double() * sims[:, i].double()
        den += weights[:, i, None].double()
    got = aggregate_views(sims, weights).double()
    # Error model: float32 Σw·s (3 products, 2 sums) over Σw + 1e-5 (3 sums) and a division: ≤ 8 roundings of
    # eps ≈ 1.19e-7 at the magnitude max|s| of the terms (a weighted mean can cancel to ~0, so absolute).
    atol = 8 * torch.finfo(torch.float32).eps * float(sims.abs().max())
    torch.testing.assert_close(got, num / (den + 1e-5), rtol=0, atol=atol)
    # all-zero weights give 0, not NaN (the 1e-5)
    assert torch.equal(aggregate_views(sims, torch.zeros(2, 3, 5, 6)), torch.zeros(2, 4, 5, 6))


def _cameras(b: int, s: int):
    k = torch.tensor([[40.0, 0.0, 11.5], [0.0, 40.0, 7.5], [0.0, 0.0, 1.0]])
    p = torch.eye(4).repeat(b, s + 1, 1, 1)
    p[..., :3, :3] = k
    for i in range(1, s + 1):  # sideways baselines of i·20 units, projection P = [K·[I|t]; 0 0 0 1]
        p[:, i, :3, 3] = k @ torch.tensor([20.0 * i * (-1) ** i, 3.0 * i, 0.0])
    return p


@pytest.mark.float_sensitive
def test_source_similarities_fold_views_into_the_batch():
    torch.manual_seed(2)
    b, s, c, d, h, w = 2, 3, 4, 5, 16, 24
    ref, src = torch.randn(b, c, h, w), torch.randn(b, s, c, h, w)
    proj = _cameras(b, s)
    hypos = torch.linspace(300, 800, d)[None, :, None, None].expand(b, d, h, w).contiguous()
    got = source_similarities(ref, src, proj[:, 0], proj[:, 1:], hypos)
    assert got.shape == (b, s, d, h, w)
    for i in range(s):  # one warp per view
        warped = homography_warp(src[:, i], proj[:, i + 1], proj[:, 0], hypos)
        expected = naive_correlation(ref, warped[:, None])[:, 0]
        # Error model: without gradient the CPU gathers the samples (gathered_correlation): the same grid,
        # corner weights and corner order as grid_sample, each sample's four-term sum and the c = 4 channel
        # mean rounded in another order; float32 vs float64: ≤ (4 + 4)·eps·mean|w·r| ≈ 8e-7 ≤ 1e-6.
        torch.testing.assert_close(got[:, i].double(), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.float_sensitive
def test_source_similarities_identity_pose_gives_feature_energy():
    torch.manual_seed(3)
    ref = torch.randn(1, 8, 8, 16)
    proj = _cameras(1, 0).expand(1, 2, 4, 4)  # the source is the reference camera
    hypos = torch.linspace(100, 900, 8)[None, :, None, None].expand(1, 8, 8, 16)
    sims = source_similarities(ref, ref[:, None], proj[:, 0], proj[:, 1:], hypos)
    energy = (ref**2).mean(dim=1)  # [1, h, w]
    # Error model: the identity warp's float32 grid misses the pixel by ~10 roundings of eps at |u| ≤ 16 px
    # and
    # depths ≤ 900 (~2e-5 px); features vary by ~1 per px, so the sample and the energy (~1) move by ~2e-5:
    # 1e-5 + 1e-4·energy.
    torch.testing.assert_close(sims[0, 0], energy.expand(8, 8, 16), rtol=1e-4, atol=1e-5)


def naive_plane_sweep_correlation(ref, src, src_proj, ref_proj, hypos):
    """Float64 loops: each reference pixel on each plane projected into the source (z ≤ 1e-6: no sample),
    bilinear with zeros outside, times the reference feature, averaged over channels."""
    b, c, h, w = src.shape
    d = hypos.shape[1]
    out = torch.zeros(b, d, h, w, dtype=torch.float64)
    for bi in range(b):
        m = src_proj[bi].double() @ torch.linalg.inv(ref_proj[bi].double())
        for di in range(d):
            for y in range(h):
                for x in range(w):
                    pt = m[:3, :3] @ torch.tensor([x, y, 1.0], dtype=torch.float64) * hypos[bi, di, y, x]
                    pt = pt + m[:3, 3]
                    if pt[2] <= 1e-6:
                        continue
                    u, v = float(pt[0] / pt[2]), float(pt[1] / pt[2])
                    x0, y0 = int(np.floor(u)), int(np.floor(v))
                    val = torch.zeros(c, dtype=torch.float64)
                    for yy, xx in ((y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)):
                        if 0 <= yy < h and 0 <= xx < w:
                            wt = (1 - abs(u - xx)) * (1 - abs(v - yy))
                            val += wt * src[bi, :, yy, xx].double()
                    out[bi, di, y, x] = (val * ref[bi, :, y, x].double()).mean()
    return out


@pytest.mark.float_sensitive
def test_gathered_correlation_matches_loops_whatever_its_blocks(monkeypatch):
    """Sideways, forward and behind-the-camera sources (samples inside, across the border, outside and
    behind): the float64 loops; blocks of a few samples (planes and pixels split) give the same bits."""
    import gcmvs.models.cost_volume as cv

    torch.manual_seed(5)
    b, c, d, h, w = 2, 4, 5, 9, 14
    ref, src = torch.randn(b, c, h, w), torch.randn(b, c, h, w)
    proj = _cameras(b, 2)
    proj[1, 2, :3, 3] = proj[1, 2, :3, :3] @ torch.tensor([5.0, -4.0, -450.0])  # planes behind it
    hypos = (torch.linspace(300, 800, d)[None, :, None, None] + 40 * torch.rand(b, 1, h, w)).contiguous()
    for view in (1, 2):
        got = cv.gathered_correlation(ref, src, proj[:, view], proj[:, 0], hypos)
        assert got.shape == (b, d, h, w) and got.dtype == torch.float32
        # Error model: the float32 grid misses the float64 position by ~10 roundings of eps at |u| ≤ 40 px
        # (~5e-5 px), the features vary by ~1 per px (~5e-5); the 4-term bilinear sum and the c-channel
        # mean add ≤ 8·eps·max|w·r| ≈ 1e-5: 1e-4 absolute.
        expected = naive_plane_sweep_correlation(ref, src, proj[:, view], proj[:, 0], hypos)
        torch.testing.assert_close(got.double(), expected, rtol=0, atol=1e-4)
        monkeypatch.setattr(cv, "_GATHER_BYTES", 7 * (c * 4 + 112))  # 7 samples per block
        assert torch.equal(cv.gathered_correlation(ref, src, proj[:, view], proj[:, 0], hypos), got)
        monkeypatch.undo()
    behind = cv.gathered_correlation(ref[1:], src[1:], proj[1:, 2], proj[1:, 0], hypos[1:])
    assert (behind == 0).float().mean() > 0.5  # most of that source's samples fall outside or behind


def test_source_similarities_gradient_reaches_features_only():
    b, s, c, d, h, w = 1, 2, 4, 3, 8, 8
    ref = torch.randn(b, c, h, w, requires_grad=True)
    src = torch.randn(b, s, c, h, w, requires_grad=True)
    proj = _cameras(b, s).requires_grad_()
    hypos = torch.full((b, d, h, w), 500.0).requires_grad_()
    source_similarities(ref, src, proj[:, 0], proj[:, 1:], hypos).sum().backward()
    assert ref.grad.abs().sum() > 0 and src.grad.abs().sum() > 0
    assert proj.grad is None and hypos.grad is None


def test_upsample_view_weights_is_nearest_x2():
    w = torch.rand(2, 3, 4, 5)
    up = upsample_view_weights(w, (8, 10))
    assert torch.equal(up, w.repeat_interleave(2, dim=2).repeat_interleave(2, dim=3))
    # twice ×2 is ×4 nearest (stage 1 -> 2 -> 3)
    assert torch.equal(upsample_view_weights(up, (16, 20)), w.repeat_interleave(4, 2).repeat_interleave(4, 3))


def test_pixelwise_net_formula_params_and_batch_independence():
    torch.manual_seed(4)
    net = PixelwiseNet()
    assert sum(p.numel() for p in net.parameters()) == 337
    x = torch.randn(6, 8, 5, 7)
    out = net(x)
    assert out.shape == (6, 5, 7) and (out > 0).all() and (out < 1).all()
    # explicit formula: three 1×1×1 conv+GN(4)+ReLU, conv with bias, sigmoid, max over D
    y = x[:, None]
    for layer in (net.conv0, net.conv1, net.conv2):
        y = F.relu(F.group_norm(F.conv3d(y, layer.conv.weight), 4, layer.gn.weight, layer.gn.bias))
    expected = torch.sigmoid(F.conv3d(y, net.conv3.weight, net.conv3.bias))[:, 0].amax(dim=1)
    torch.testing.assert_close(out, expected)
    # GroupNorm is per sample, so folding (batch × view) pairs into N changes nothing
    torch.testing.assert_close(net(x[2:3]), out[2:3])
    # eval mode without gradient: pair by pair, the 1×1×1 convs as matrix products (sums of ≤ 16 terms in
    # another order, a few ulp of values ≤ ~10 before the sigmoid): float32 defaults (rtol 1.3e-6, atol 1e-5)
    net.eval()
    with torch.no_grad():
        torch.testing.assert_close(net(x), expected)
    assert set(net.reference_keys()) == set(net.state_dict())
