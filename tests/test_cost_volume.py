"""Correlation cost volume, view-weight aggregation and PixelwiseNet against naive loops.

Float comparisons (error model): each float32 comparison states its own; the PixelwiseNet ones
compare the same arithmetic (``assert_close`` float32 defaults, rtol 1.3e-6, atol 1e-5)."""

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
        # Error model: the same float32 warp (the per-view homographies folded into the batch change no
        # element's arithmetic); the c = 4 channel mean in float32 vs float64: ≤ 4·eps·mean|w·r| ≈ 4e-7 ≤
        # 1e-6.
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
    assert set(net.reference_keys()) == set(net.state_dict())
