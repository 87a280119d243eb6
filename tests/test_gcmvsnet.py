"""Depth hypotheses, the 3-D U-Net and the full GC-MVSNet cascade.

Float comparisons (error model): float64 results against float64 references round ~10–10³ times at
eps ≈ 2.2e-16 relative to O(1)–O(10³) magnitudes, ≲ 1e-13 relative, below the 1e-12 … 1e-9 tolerances
used; float32 comparisons carry their own comment.
``assert_close`` with its float32 defaults (rtol 1.3e-6, atol 1e-5) compares the same arithmetic, or
probabilities summing to 1 over ≤ 48 planes (≤ 48 roundings of 6e-8 ≈ 3e-6 ≤ 1e-5)."""

import copy
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from gcmvs.geometry import projection_matrix, scale_intrinsics
from gcmvs.models.hypotheses import base_interval, local_hypotheses, uniform_hypotheses
from gcmvs.models.regularization import CostRegNet


def dtu_depth_values(batch: int = 1, start: float = 425.0, interval: float = 2.65, n: int = 192):
    """The DTU loader's float32 ``np.arange`` hypotheses, [batch, n]."""
    vals = np.arange(start, start + interval * n, interval, dtype=np.float32)
    assert len(vals) == n
    return torch.from_numpy(vals).expand(batch, n).clone()


# ----------------------------------------------------------------------------------------------------
# hypotheses


def test_base_interval_is_191_over_192_of_the_file_interval_from_batch_element_0():
    dv = dtu_depth_values()
    assert float(dv[0, -1]) == pytest.approx(931.1488, abs=1e-4)
    assert base_interval(dv) == pytest.approx(2.6361917, abs=1e-6)
    mixed = torch.cat([dv, dv * 2])  # sample 1 spans twice the range
    assert base_interval(mixed) == pytest.approx(2.6361917, abs=1e-6)  # the reference's quirk
    per = base_interval(mixed, per_sample=True)
    torch.testing.assert_close(per, torch.tensor([2.6361917, 2 * 2.6361917]), rtol=1e-6, atol=0)


@pytest.mark.float_sensitive
def test_uniform_hypotheses_float32_order_and_float64_values():
    dv = torch.cat([dtu_depth_values(), dtu_depth_values(start=500.0, interval=1.5)])
    hyp = uniform_hypotheses(dv, 48, 4, 6)
    assert hyp.shape == (2, 48, 4, 6) and hyp.dtype == torch.float32
    for b in range(2):
        v0, vl = float(dv[b, 0]), float(dv[b, -1])
        # float64 re-derivation: 48 planes from first to last inclusive
        ref64 = [v0 + k * (vl - v0) / 47 for k in range(48)]
        # Error model: float32 v0 + k·((vl − v0)/47): three roundings at ≤ |vl − v0| ≈ 506 and one at |v| ≤
        # 931,
        # ≤ eps/2·(3·506 + 931) ≈ 1.3·eps·|v| at the far planes (eps ≈ 1.19e-7): rtol 2e-7 ≈ 1.7·eps.
        np.testing.assert_allclose(hyp[b, :, 2, 3].double().numpy(), ref64, rtol=2e-7, atol=0)
        # the reference's float32 order v0 + k·((vl − v0)/(n − 1)), bit for bit
        f = np.float32
        step = (f(vl) - f(v0)) / f(47)
        ref32 = np.array([f(v0) + f(k) * step for k in range(48)], dtype=np.float32)
        assert np.array_equal(hyp[b, :, 0, 0].numpy(), ref32)
        assert torch.equal(hyp[b], hyp[b, :, :1, :1].expand(48, 4, 6))


def test_uniform_hypotheses_unchanged_by_the_reference_full_resolution_resample():
    dv = dtu_depth_values(2)
    full = uniform_hypotheses(dv, 48, 64, 96)
    down = F.interpolate(full[:, None], size=(48, 16, 24), mode="trilinear", align_corners=False)[:, 0]
    assert torch.equal(down, uniform_hypotheses(dv, 48, 16, 24))


def naive_bilinear_upsample(img: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """Float64 bilinear resize with half-pixel centres (align_corners=False), edge-clamped; img [h, w]."""
    h, w = img.shape
    out = np.empty((out_h, out_w))
    for y in range(out_h):
        sy = max((y + 0.5) * h / out_h - 0.5, 0.0)
        y0 = int(math.floor(sy))
        y1, ly = min(y0 + 1, h - 1), sy - y0
        for x in range(out_w):
            sx = max((x + 0.5) * w / out_w - 0.5, 0.0)
            x0 = int(math.floor(sx))
            x1, lx = min(x0 + 1, w - 1), sx - x0
            out[y, x] = (1 - ly) * ((1 - lx) * img[y0, x0] + lx * img[y0, x1]) + ly * (
                (1 - lx) * img[y1, x0] + lx * img[y1, x1]
            )
    return out


@pytest.mark.float_sensitive
@pytest.mark.parametrize("stage_div", [2, 1])
def test_local_hypotheses_match_float64_rederivation(stage_div):
    torch.manual_seed(0)
    full_h, full_w, n, ratio = 16, 24, 8, 0.8
    prev = 600.0 + 100.0 * torch.rand(2, full_h // (2 * stage_div), full_w // (2 * stage_div))
    interval = base_interval(dtu_depth_values())
    half = n / 2 * (ratio * interval)
    h, w = full_h // stage_div, full_w // stage_div
    hyp = local_hypotheses(prev, n, half, (full_h, full_w), (h, w))
    assert hyp.shape == (2, n, h, w)
    # Error model: float32 bilinear upsampling (4 products, 3 sums), − half + k·step (3) and the ×1/2 block
    # mean
    # (4): ≤ 14 roundings of eps/2 at the depths' magnitude (≤ 700 + half).
    atol = 14 * torch.finfo(torch.float32).eps / 2 * float(prev.max() + half)
    for b in range(2):
        cur = naive_bilinear_upsample(prev[b].double().numpy(), full_h, full_w)
        planes = np.stack([cur - half + k * (2 * half) / (n - 1) for k in range(n)])  # [n, H, W]
        if stage_div == 2:  # trilinear ×1/2 with half-pixel centres = mean of each 2×2 block
            planes = planes.reshape(n, h, 2, w, 2).mean(axis=(2, 4))
        np.testing.assert_allclose(hyp[b].double().numpy(), planes, rtol=0, atol=atol)
    # spacing n·r·I/(n−1) and centre = the (upsampled) previous depth; a difference of two planes: 2x the
    # error
    spacing = hyp[:, 1:] - hyp[:, :-1]
    torch.testing.assert_close(spacing, torch.full_like(spacing, 2 * half / (n - 1)), rtol=0, atol=2 * atol)


def test_local_hypotheses_detach_do_not_clamp_and_accept_per_sample_ranges():
    prev = torch.full((2, 4, 4), 426.0, requires_grad=True)
    hyp = local_hypotheses(prev, 32, 32 / 2 * 2.0 * 2.636, (8, 8), (8, 8))
    assert not hyp.requires_grad
    assert hyp.min() < 425.0 - 50  # below the file range: no clamping
    per = local_hypotheses(prev, 32, torch.tensor([10.0, 20.0]), (8, 8), (4, 4))
    for b, half in enumerate((10.0, 20.0)):
        assert torch.equal(per[b], local_hypotheses(prev[b : b + 1], 32, half, (8, 8), (4, 4))[0])


def test_local_hypotheses_follow_the_reference_float32_order_bit_for_bit():
    """Spec §1.7: ``min + k·((max − min)/(n − 1))``, min, max = cur ∓ half in float32 (checkpoint parity)."""
    g = torch.Generator().manual_seed(3)
    prev = 425 + 500 * torch.rand(2, 4, 5, generator=g)
    n, half = 32, 32 / 2 * 0.8 * 2.6361917
    cur = F.interpolate(prev[:, None], size=(8, 10), mode="bilinear", align_corners=False)[:, 0]
    lo, hi = cur - half, cur + half
    k = torch.arange(n, dtype=torch.float32).view(1, n, 1, 1)
    want = lo[:, None] + k * ((hi - lo) / (n - 1))[:, None]
    assert torch.equal(local_hypotheses(prev, n, half, (8, 10), (8, 10)), want)


def test_local_hypotheses_clamp_shifts_windows_into_the_range():
    prev = torch.tensor([[[426.0, 600.0], [930.0, 1000.0]]], dtype=torch.float64)  # near, inside, near, above
    half = 32 / 2 * 2.0 * 2.636
    dmin, dmax = torch.tensor([425.0], dtype=torch.float64), torch.tensor([931.0], dtype=torch.float64)
    free = local_hypotheses(prev, 32, half, (2, 2), (2, 2))
    hyp = local_hypotheses(prev, 32, half, (2, 2), (2, 2), (dmin, dmax))
    assert hyp.min() >= 425.0 - 1e-9 and hyp.max() <= 931.0 + 1e-9
    torch.testing.assert_close(hyp[..., 0, 1], free[..., 0, 1], rtol=0, atol=0)  # fits: unchanged
    torch.testing.assert_close(hyp[:, 0, 0, 0], dmin)  # shifted up to start at depth_min
    torch.testing.assert_close(hyp[:, -1, 1, 1], dmax)  # shifted down to end at depth_max
    torch.testing.assert_close(hyp[:, 1:] - hyp[:, :-1], free[:, 1:] - free[:, :-1])  # same spacing
    narrow = local_hypotheses(prev, 32, half, (2, 2), (2, 2), (dmin, dmin + 10))  # window wider than range
    assert (narrow[:, 0] == 425.0).all()


def test_clamp_hypotheses_keeps_every_stage_inside_each_samples_range():
    from gcmvs.models import GCMVSNet

    torch.manual_seed(0)
    batch = tiny_batch(b=2)
    model = GCMVSNet(clamp_hypotheses=True).eval()
    with torch.no_grad():
        out = model(batch)
    lo, hi = batch["depth_values"][:, 0], batch["depth_values"][:, -1]
    for stage in ("stage2", "stage3"):
        hyp = out[stage]["depth_values"].flatten(1)
        assert (hyp.min(1).values >= lo - 1e-3).all() and (hyp.max(1).values <= hi + 1e-3).all()
    assert model.hparams["clamp_hypotheses"] is True
    model.clamp_hypotheses = False  # the reference behaviour on the same weights leaves the range here
    with torch.no_grad():
        free = model(batch)["stage2"]["depth_values"].flatten(1)
    assert (free.min(1).values < lo - 1).any() or (free.max(1).values > hi + 1).any()


# ----------------------------------------------------------------------------------------------------
# 3-D U-Net


def test_costregnet_parameters_shape_and_errors():
    net = CostRegNet(1, 8)
    assert sum(p.numel() for p in net.parameters()) == 291_312
    x = torch.randn(2, 1, 16, 8, 24)
    assert net(x).shape == (2, 1, 16, 8, 24)
    with pytest.raises(ValueError, match="divisible by 8"):
        net(torch.randn(1, 1, 12, 8, 8))
    alt = CostRegNet(1, 8, ws_per_output=True)
    alt.load_state_dict(net.state_dict())
    assert (alt(x) - net(x)).abs().max() > 1e-4
    assert set(net.reference_keys()) == set(net.state_dict())


@pytest.mark.float_sensitive
@pytest.mark.parametrize("norm", ["gn_ws", "bn"])
def test_costregnet_without_gradient_matches_float64(norm):
    """Without gradients the CPU U-Net runs channels-last (its own GroupNorm statistics); with them, the
    plain layout. Both give the float64 network's costs.

    Error model: each of the 11 layers sums ≤ 64·27 float32 products and normalises (relative error ~1e-6
    of its scale); the ReLU/skip network keeps that near 1e-6 of the O(1) output (measured 3e-6 on DTU-sized
    volumes), so 1e-4 is wide, while a wrong group statistic or a permuted layout changes costs by O(0.1)."""
    torch.manual_seed(3)
    net = CostRegNet(1, 8, norm=norm).eval()
    for m in net.modules():  # non-trivial statistics and affine parameters
        if isinstance(m, (torch.nn.GroupNorm, torch.nn.BatchNorm3d)):
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.normal_(0, 0.3)
        if isinstance(m, torch.nn.BatchNorm3d):
            m.running_mean.normal_(0, 0.5)
            m.running_var.uniform_(0.5, 2)
    x = torch.randn(2, 1, 16, 24, 32) * 2 + 1
    ref = copy.deepcopy(net).double()(x.double())
    with torch.no_grad():
        fast = net(x)
    plain = net(x).detach()
    assert fast.is_contiguous() and fast.shape == ref.shape
    for ours in (fast, plain):
        assert (ours.double() - ref).abs().max() <= 1e-4 * ref.abs().max()


# ----------------------------------------------------------------------------------------------------
# the full cascade


def tiny_batch(b: int = 2, n: int = 3, h: int = 32, w: int = 64, extra_views: int = 0, seed: int = 0) -> dict:
    """Random images, a row of cameras looking down +z; sample b spans [425 + 50·b, 931 + 50·b]."""
    gen = torch.Generator().manual_seed(seed)
    v = n + extra_views
    k = torch.tensor([[80.0, 0.0, w / 2], [0.0, 80.0, h / 2], [0.0, 0.0, 1.0]]).expand(b, v, 3, 3).clone()
    e = torch.eye(4).repeat(b, v, 1, 1)
    e[:, :, 0, 3] = 40.0 * torch.arange(v) * (-1.0) ** torch.arange(v)
    dv = torch.stack([dtu_depth_values(start=425.0 + 50 * i)[0] for i in range(b)])
    return {
        "imgs": torch.rand(b, v, 3, h, w, generator=gen)[:, :n],
        "intrinsics": k,
        "extrinsics": e,
        "depth_values": dv,
    }


@pytest.fixture(scope="module")
def model():
    from gcmvs.models import GCMVSNet

    torch.manual_seed(0)
    return GCMVSNet()


def test_total_parameter_count(model):
    assert sum(p.numel() for p in model.parameters()) == 1_235_979


def test_forward_shapes_heads_and_stage1_range(model):
    batch = tiny_batch()
    with torch.no_grad():
        out = model(batch)
    sizes = {"stage1": (8, 16), "stage2": (16, 32), "stage3": (32, 64)}
    for (stage, (h, w)), d in zip(sizes.items(), (48, 32, 8), strict=True):
        o = out[stage]
        assert o["depth"].shape == (2, h, w) and o["confidence"].shape == (2, h, w)
        assert o["prob_volume"].shape == (2, d, h, w) and o["depth_values"].shape == (2, d, h, w)
        assert all(torch.isfinite(t).all() for t in o.values())
        torch.testing.assert_close(o["prob_volume"].sum(1), torch.ones(2, h, w))
        idx = o["prob_volume"].argmax(1, keepdim=True)
        assert torch.equal(o["depth"], o["depth_values"].gather(1, idx)[:, 0])
        assert torch.equal(o["confidence"], o["prob_volume"].amax(1))
    dv = batch["depth_values"]
    d1 = out["stage1"]["depth"]
    assert (d1 >= dv[:, :1, None]).all() and (d1 <= dv[:, -1:, None]).all()
    # stage 2 is centred on stage 1, with the interval of batch element 0 for both samples
    spacing = out["stage2"]["depth_values"].diff(dim=1)
    half = 32 / 2 * 0.8 * base_interval(dv)
    torch.testing.assert_close(spacing, torch.full_like(spacing, 2 * half / 31), rtol=0, atol=1e-3)


@pytest.mark.float_sensitive
def test_per_sample_range_changes_only_mixed_batches():
    from gcmvs.models import GCMVSNet

    torch.manual_seed(0)
    ref, per = GCMVSNet(), GCMVSNet(per_sample_range=True)
    per.load_state_dict(ref.state_dict())
    batch = tiny_batch(b=2, n=2)
    batch["depth_values"][1] = batch["depth_values"][1] * 1.5  # sample 1: 1.5× the range
    with torch.no_grad():
        a, b = ref(batch), per(batch)
    assert torch.equal(a["stage1"]["depth_values"], b["stage1"]["depth_values"])
    s_a, s_b = a["stage3"]["depth_values"].diff(dim=1), b["stage3"]["depth_values"].diff(dim=1)
    # Error model: plane spacings are differences of float32 depths ≤ ~1400 mm after ~10 roundings each:
    # ≤ 2·10·eps/2·1400 ≈ 1.7e-3 worst, ~4e-4 as a random walk; sample 0's range is the same in both
    # (assert_close's float32 default, 1.3e-6 relative + 1e-5, holds for the identical arithmetic).
    torch.testing.assert_close(s_a[0], s_b[0])
    torch.testing.assert_close(s_b[1], 1.5 * s_a[1], rtol=1e-3, atol=1e-3)


def test_gradients_reach_every_parameter(model):
    model.zero_grad()
    out = model(tiny_batch(b=1, seed=1))
    gen = torch.Generator().manual_seed(0)
    loss = sum(
        (o["prob_volume"] * torch.rand(o["prob_volume"].shape, generator=gen)).sum() for o in out.values()
    )
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())


def test_later_stages_do_not_backpropagate_into_earlier_ones(model):
    model.zero_grad()
    out = model(tiny_batch(b=1, seed=2))
    out["stage2"]["prob_volume"][:, 0].sum().backward()
    with_grad = {n for n, p in model.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}

    def reached(prefix):
        return any(n.startswith(prefix) for n in with_grad)

    # stage-1 view weights are detached, hypotheses come from the detached stage-1 depth
    assert not reached("view_weight_net.") and not reached("cost_regularization.0.")
    assert not reached("cost_regularization.2.") and not reached("feature.out3.")
    assert reached("cost_regularization.1.") and reached("feature.out2.") and reached("fmt.")


def test_forward_uses_the_first_n_cameras_and_checks_inputs(model):
    batch = tiny_batch(extra_views=2)
    exact = dict(batch, intrinsics=batch["intrinsics"][:, :3], extrinsics=batch["extrinsics"][:, :3])
    with torch.no_grad():
        a, b = model(batch), model(exact)
    assert torch.equal(a["stage3"]["prob_volume"], b["stage3"]["prob_volume"])
    with pytest.raises(ValueError, match="divisible by 32"):
        model(tiny_batch(h=48))
    with pytest.raises(ValueError, match="at least one source"):
        model(tiny_batch(n=1))
    with pytest.raises(KeyError, match="depth_values"):
        model({k: v for k, v in batch.items() if k != "depth_values"})
    bad = dict(batch, depth_values=batch["depth_values"].clone())
    bad["depth_values"][0, -1] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        model(bad)


def test_constructor_validates_settings():
    from gcmvs.models import GCMVSNet

    with pytest.raises(ValueError, match="multiples of 8"):
        GCMVSNet(ndepths=(48, 30, 8))
    with pytest.raises(ValueError, match="3 values"):
        GCMVSNet(depth_interval_ratios=(2.0, 0.8))


def _check_amp_outputs(out):
    for o in out.values():
        assert o["prob_volume"].dtype == torch.float32 and o["depth_values"].dtype == torch.float32
        assert all(torch.isfinite(t).all() for t in o.values())
        torch.testing.assert_close(o["prob_volume"].sum(1), torch.ones_like(o["depth"]))


def test_cpu_bfloat16_autocast(model):
    batch = tiny_batch(b=1, seed=3)
    projs = [
        projection_matrix(scale_intrinsics(batch["intrinsics"], 1 / s), batch["extrinsics"])
        for s in (4, 2, 1)
    ]
    with torch.no_grad():
        views = model.features(batch["imgs"])
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = model.depth_cascade(views, projs, batch["depth_values"])
        full = model.depth_cascade(views, projs, batch["depth_values"])
        with torch.autocast("cpu", dtype=torch.bfloat16):
            whole = model(batch)
    _check_amp_outputs(out)
    _check_amp_outputs(whole)
    # planes are never computed in low precision
    assert torch.equal(out["stage1"]["depth_values"], full["stage1"]["depth_values"])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_full_model_under_cuda_float16_autocast(model):
    net = copy.deepcopy(model).cuda()
    batch = {k: v.cuda() for k, v in tiny_batch(seed=4).items()}
    with torch.autocast("cuda", dtype=torch.float16):
        out = net(batch)
        loss = sum(o["prob_volume"].mean() for o in out.values())
    loss.backward()
    _check_amp_outputs(out)
    assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)
    with torch.no_grad():
        fp32 = net(batch)
    agree = (out["stage1"]["depth"] == fp32["stage1"]["depth"]).float().mean()
    assert agree > 0.9


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu(model):
    batch = tiny_batch(seed=5)
    with torch.no_grad():
        cpu = model(batch)
        gpu = copy.deepcopy(model).cuda()({k: v.cuda() for k, v in batch.items()})
    for stage in cpu:
        torch.testing.assert_close(
            gpu[stage]["prob_volume"].cpu(), cpu[stage]["prob_volume"], rtol=0, atol=1e-3
        )
        assert (gpu[stage]["depth"].cpu() == cpu[stage]["depth"]).float().mean() > 0.99


def test_hydra_config_instantiates_the_paper_model():
    from pathlib import Path

    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(Path(__file__).resolve().parents[1] / "conf" / "model" / "gcmvsnet.yaml")
    net = instantiate(cfg)
    assert net.ndepths == (48, 32, 8) and net.depth_interval_ratios == (2.0, 0.8, 0.4)
    assert not net.per_sample_range
