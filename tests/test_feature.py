"""Deformable layers and feature pyramids: naive float64 references, init, shapes, reference keys.

Float comparisons (error model): float64 results against float64 references round ~10–10³ times at
eps ≈ 2.2e-16 relative to O(1)–O(10³) magnitudes, ≲ 1e-13 relative, below the 1e-12 … 1e-9 tolerances
used; float32 comparisons carry their own comment."""

import math
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from gcmvs.models.dcn import DeformConv2d, DeformConvGNReLU, ModulatedDeformConv, renamed_reference_keys
from gcmvs.models.feature import DeformableFPN, PlainFPN

STATE_DICT_FILE = Path(__file__).resolve().parents[2] / "shared" / "spec" / "official-state-dict.txt"


def reference_shapes(prefix: str) -> dict[str, tuple[int, ...]]:
    """Reference state-dict keys under ``prefix`` (prefix removed) with their shapes."""
    if not STATE_DICT_FILE.is_file():
        pytest.skip(f"reference state-dict listing not found ({STATE_DICT_FILE.name} beside the repository)")
    shapes = {}
    for line in STATE_DICT_FILE.read_text().splitlines():
        if line.startswith(prefix):
            key, shape = line.split(" ", 1)
            shapes[key[len(prefix) :]] = tuple(int(s) for s in shape.strip("() ").split(",") if s.strip())
    return shapes


def bilinear_zeros(x: torch.Tensor, py: torch.Tensor, px: torch.Tensor) -> torch.Tensor:
    """Sample x [B, C, H, W] at real pixel positions py, px [B, h, w]; corners outside the image count 0."""
    b, c, height, width = x.shape
    y0, x0 = py.floor(), px.floor()
    out = 0
    for dy, wy in ((0, 1 - (py - y0)), (1, py - y0)):
        for dx, wx in ((0, 1 - (px - x0)), (1, px - x0)):
            yy, xx = y0 + dy, x0 + dx
            valid = (yy >= 0) & (yy < height) & (xx >= 0) & (xx < width)
            idx = (yy.clamp(0, height - 1) * width + xx.clamp(0, width - 1)).long().flatten(1)
            vals = x.flatten(2).gather(2, idx[:, None].expand(b, c, -1)).view(b, c, *py.shape[1:])
            out = out + vals * (wy * wx * valid)[:, None]
    return out


def naive_deform_conv(x, offset, mask, weight, bias, stride, padding):
    """Modulated deformable conv, one kernel tap at a time; offsets (dy, dx) per tap as torchvision."""
    k = weight.shape[-1]
    h_out, w_out = offset.shape[-2:]
    base_y = (torch.arange(h_out, dtype=x.dtype) * stride - padding)[:, None]
    base_x = (torch.arange(w_out, dtype=x.dtype) * stride - padding)[None, :]
    out = torch.zeros(x.shape[0], weight.shape[0], h_out, w_out, dtype=x.dtype)
    for i in range(k):
        for j in range(k):
            p = i * k + j
            sampled = bilinear_zeros(x, base_y + i + offset[:, 2 * p], base_x + j + offset[:, 2 * p + 1])
            out += torch.einsum("oc,bchw->bohw", weight[:, :, i, j], sampled * mask[:, p : p + 1])
    return out if bias is None else out + bias[None, :, None, None]


@pytest.mark.float_sensitive
@pytest.mark.parametrize(("k", "stride"), [(3, 1), (5, 2)])
def test_deform_conv_zero_offsets_is_plain_conv(k, stride):
    torch.manual_seed(0)
    layer = DeformConv2d(4, 6, k, stride)
    x = torch.randn(2, 4, 12, 10)
    expected = F.conv2d(x, layer.weight, None, stride, k // 2)
    # Error model: the same K-term float32 sums (K = 4·k² = 36 or 100) in two orders. Rounding errors add like
    # a random walk, ~√K·eps·‖terms‖ ≈ 10·1.19e-7·0.5 ≈ 6e-7 per output (eps = 2^-23), ~4x that at the worst
    # of
    # ~2k outputs; 1e-5 + 1e-5·|y| is 4x above (every rounding one way, K·eps·Σ|terms| ≈ 1e-4, does not
    # occur).
    torch.testing.assert_close(layer(x), expected, atol=1e-5, rtol=1e-5)


@pytest.mark.float_sensitive
def test_modulated_deform_conv_zero_offsets_is_half_conv_plus_bias():
    torch.manual_seed(0)
    layer = ModulatedDeformConv(4, 6)
    with torch.no_grad():
        layer.bias.normal_()
    x = torch.randn(2, 4, 9, 11)
    expected = 0.5 * F.conv2d(x, layer.weight, None, 1, 1) + layer.bias[None, :, None, None]
    # Error model: as above, K = 36-term float32 sums in two orders (~√K·eps·‖terms‖ ≈ 4e-7), plus 2 roundings
    torch.testing.assert_close(layer(x), expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize(("k", "stride"), [(3, 1), (5, 2)])
def test_deform_conv_matches_naive_reference(k, stride):
    """Random offset/modulator predictors (fractional, partly out-of-image offsets), mask = 2·sigmoid."""
    torch.manual_seed(1)
    layer = DeformConv2d(3, 5, k, stride).double()
    with torch.no_grad():
        for conv in (layer.offset_conv, layer.modulator_conv):
            conv.weight.normal_(0, 0.5)
            conv.bias.normal_(0, 1.0)
    x = torch.randn(2, 3, 10, 9, dtype=torch.float64)
    pad = k // 2
    offset = F.conv2d(x, layer.offset_conv.weight, layer.offset_conv.bias, stride, pad)
    mask = 2 * torch.sigmoid(F.conv2d(x, layer.modulator_conv.weight, layer.modulator_conv.bias, stride, pad))
    assert offset.abs().max() > 2  # some taps land outside the image
    expected = naive_deform_conv(x, offset, mask, layer.weight, None, stride, pad)
    torch.testing.assert_close(layer(x), expected, atol=1e-10, rtol=1e-10)


def test_modulated_deform_conv_matches_naive_reference():
    """Offsets are the first 2·k² predictor channels, the mask sigmoid of the last k²."""
    torch.manual_seed(2)
    layer = ModulatedDeformConv(3, 4).double()
    with torch.no_grad():
        layer.offset_mask_conv.weight.normal_(0, 0.5)
        layer.offset_mask_conv.bias.normal_(0, 1.0)
        layer.bias.normal_()
    x = torch.randn(2, 3, 8, 11, dtype=torch.float64)
    pred = F.conv2d(x, layer.offset_mask_conv.weight, layer.offset_mask_conv.bias, 1, 1)
    expected = naive_deform_conv(x, pred[:, :18], torch.sigmoid(pred[:, 18:]), layer.weight, layer.bias, 1, 1)
    torch.testing.assert_close(layer(x), expected, atol=1e-10, rtol=1e-10)


def test_initialisation():
    torch.manual_seed(0)
    fpn = DeformableFPN()
    for m in fpn.modules():
        if isinstance(m, DeformConv2d):
            for conv in (m.offset_conv, m.modulator_conv):
                assert not conv.weight.any() and not conv.bias.any()
            bound = math.sqrt(6.0 / m.weight[0].numel())  # Kaiming-uniform, fan_in, ReLU gain
            assert 0.9 * bound < m.weight.abs().max() <= bound
        elif isinstance(m, ModulatedDeformConv):
            assert not m.offset_mask_conv.weight.any() and not m.offset_mask_conv.bias.any()
            assert not m.bias.any()
            bound = 1.0 / math.sqrt(m.weight[0].numel())
            assert 0.9 * bound < m.weight.abs().max() <= bound
        elif isinstance(m, torch.nn.GroupNorm):
            assert m.num_groups == 4 and (m.weight == 1).all() and not m.bias.any()


def test_parameter_counts():
    fpn = DeformableFPN()
    counts = {name: sum(p.numel() for p in child.parameters()) for name, child in fpn.named_children()}
    assert counts == {
        "conv0": 3551,
        "conv1": 30809,
        "conv2": 77105,
        "out1": 52369,
        "inner1": 544,
        "inner2": 288,
        "out2": 63740,
        "out3": 61428,
    }
    assert sum(counts.values()) == 289_834


def test_reference_keys_cover_state_dict():
    """No listing needed: one distinct reference key per state-dict entry, nested renames applied."""
    fpn = DeformableFPN()
    keys = fpn.reference_keys()
    assert keys.keys() == fpn.state_dict().keys()
    assert len(set(keys.values())) == len(keys) == 125
    assert keys["conv0.0.conv.weight"] == "conv0.0.conv.regular_conv.weight"
    assert keys["out2.7.offset_mask_conv.bias"] == "out2.7.conv_offset_mask.bias"
    assert keys["out1.0.conv.weight"] == "out1.0.conv.weight"
    assert DeformConvGNReLU(3, 8).reference_keys()["conv.weight"] == "conv.regular_conv.weight"


def test_reference_keys_match_official_state_dict():
    shapes = reference_shapes("feature.")
    fpn = DeformableFPN()
    keys = fpn.reference_keys()
    assert sorted(keys.values()) == sorted(shapes)  # a bijection onto exactly the reference set
    state = fpn.state_dict()
    assert {k: tuple(state[k].shape) for k in keys} == {k: shapes[r] for k, r in keys.items()}


def test_ws_head_matches_formula():
    """out1 starts with a weight-standardised 1×1 conv: (w − mean) / (unbiased std + 1e-5) per filter."""
    torch.manual_seed(0)
    block = DeformableFPN().out1[0].double()
    x = torch.randn(2, 32, 4, 6, dtype=torch.float64)
    w = block.conv.weight
    w_std = (w - w.mean(dim=(1, 2, 3), keepdim=True)) / (w.std(dim=(1, 2, 3), keepdim=True) + 1e-5)
    expected = F.relu(F.group_norm(F.conv2d(x, w_std), 4, block.gn.weight, block.gn.bias))
    torch.testing.assert_close(block(x), expected, atol=1e-10, rtol=1e-10)


@pytest.mark.parametrize(
    "fpn_factory", [DeformableFPN, lambda: PlainFPN(norm="bn"), lambda: PlainFPN(norm="gn")]
)
@pytest.mark.float_sensitive
def test_pyramid_wiring_and_shapes(fpn_factory):
    """stage1 = out1(c2), stage2 = out2(up(c2) + inner1(c1)), stage3 = out3(up(·) + inner2(c0))."""
    torch.manual_seed(0)
    fpn = fpn_factory().eval()
    x = torch.rand(2, 3, 32, 40)
    with torch.no_grad():
        out = fpn(x)
        c0 = fpn.conv0(x)
        c1 = fpn.conv1(c0)
        c2 = fpn.conv2(c1)
        up = lambda t: t.repeat_interleave(2, dim=2).repeat_interleave(2, dim=3)  # noqa: E731 nearest ×2
        intra = up(c2) + fpn.inner1(c1)
        expected = {
            "stage1": fpn.out1(c2),
            "stage2": fpn.out2(intra),
            "stage3": fpn.out3(up(intra) + fpn.inner2(c0)),
        }
    assert {k: v.shape for k, v in out.items()} == {
        "stage1": (2, 32, 8, 10),
        "stage2": (2, 16, 16, 20),
        "stage3": (2, 8, 32, 40),
    }
    # Error model: the same layers on the same tensors; only a kernel picking another summation order for the
    # recomposed calls can differ, ~√K·eps·|y| per convolution (K ≤ 9·32 = 288: ≈ 2e-6), the normalisations
    # keep |y| = O(1) across the ≤ 3 layers after a difference can start: ≲ 6e-6 ≤ 1e-5 + 1e-5·|y|.
    for k in expected:
        torch.testing.assert_close(out[k], expected[k], atol=1e-5, rtol=1e-5)


@pytest.mark.float_sensitive
def test_base_channels_and_multiview_batch():
    """Views flattened into the batch give the features of one view at a time (GroupNorm is per sample)."""
    torch.manual_seed(0)
    fpn = DeformableFPN(base_channels=4)
    imgs = torch.rand(2, 3, 3, 32, 32)  # [B, V, 3, H, W]
    with torch.no_grad():
        batched = fpn(imgs.flatten(0, 1))
        single = [fpn(imgs[:, v]) for v in range(3)]
    assert batched["stage1"].shape == (6, 16, 8, 8) and batched["stage3"].shape == (6, 4, 32, 32)
    # Error model: batch 6 or 2 may pick convolution kernels with other summation orders: ~√K·eps·|y| per
    # convolution (K ≤ 9·16 = 144: ≈ 1.4e-6) over the pyramid's ~8 convolutions, GroupNorm keeping |y| = O(1):
    # a random walk of ~√8·1.4e-6 ≈ 4e-6 ≤ 1e-5 + 1e-5·|y|.
    for k in batched:
        torch.testing.assert_close(
            batched[k].unflatten(0, (2, 3)), torch.stack([s[k] for s in single], 1), atol=1e-5, rtol=1e-5
        )


@pytest.mark.parametrize("fpn_factory", [DeformableFPN, PlainFPN])
def test_gradients_reach_every_parameter(fpn_factory):
    torch.manual_seed(0)
    fpn = fpn_factory()
    out = fpn(torch.rand(2, 3, 32, 32))
    sum((v * torch.randn_like(v)).sum() for v in out.values()).backward()
    no_grad = [n for n, p in fpn.named_parameters() if p.grad is None or not p.grad.any()]
    assert not no_grad


def test_plain_fpn_parameter_count():
    # conv0 216+16+576+16; conv1 3200+32+2·(2304+32); conv2 12800+64+2·(9216+64);
    # heads 1024+4608+2304; laterals 512+32, 256+32
    expected = 824 + 7904 + 31424 + 1024 + 4608 + 2304 + 544 + 288
    assert sum(p.numel() for p in PlainFPN(norm="bn").parameters()) == expected == 48_920
    assert sum(p.numel() for p in PlainFPN(norm="gn").parameters()) == expected


def _original_fpn_keys(arf: bool) -> set[str]:
    """State-dict keys of CasMVSNet's (``arch_mode="fpn"``) / TransMVSNet's ``FeatureNet``, written out from
    their layout: ``Conv2d`` wrappers with children ``conv`` and ``bn``, DCNs with ``conv_offset_mask``."""
    bn = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")

    def block(prefix: str) -> set[str]:
        return {f"{prefix}.conv.weight"} | {f"{prefix}.bn.{k}" for k in bn}

    keys = {
        k
        for name, n in (("conv0", 2), ("conv1", 3), ("conv2", 3))
        for i in range(n)
        for k in block(f"{name}.{i}")
    }
    keys |= {f"inner{i}.{k}" for i in (1, 2) for k in ("weight", "bias")}
    for head in ("out1", "out2", "out3"):
        if not arf:
            keys.add(f"{head}.weight")
            continue
        keys |= block(f"{head}.0")
        keys |= {
            f"{head}.{i}.{k}"
            for i in (1, 4, 7)
            for k in ("weight", "bias", "conv_offset_mask.weight", "conv_offset_mask.bias")
        }
        keys |= {f"{head}.{i}.{k}" for i in (2, 5) for k in bn}
    return keys


@pytest.mark.parametrize("arf", [False, True])
def test_plain_fpn_keys_are_the_originals(arf):
    fpn = PlainFPN(norm="bn", arf=arf)
    keys = renamed_reference_keys(fpn)
    assert keys.keys() == fpn.state_dict().keys()
    assert set(keys.values()) == _original_fpn_keys(arf)
    if not arf:
        assert set(fpn.state_dict()) == _original_fpn_keys(arf)


def test_bad_input():
    fpn = DeformableFPN()
    with pytest.raises(ValueError, match="divisible by 4"):
        fpn(torch.rand(1, 3, 30, 32))
    with pytest.raises(ValueError, match=r"\[N, 3, H, W\]"):
        fpn(torch.rand(1, 1, 32, 32))
    with pytest.raises(ValueError, match="norm"):
        PlainFPN(norm="ln")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    torch.manual_seed(0)
    fpn = DeformableFPN()
    with torch.no_grad():
        for m in fpn.modules():  # non-zero offsets and masks exercise the deformable sampling
            if isinstance(m, torch.nn.Conv2d) and not m.weight.any():
                m.weight.normal_(0, 0.1)
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        cpu = fpn(x)
        gpu = fpn.cuda()(x.cuda())
    for k in cpu:
        torch.testing.assert_close(gpu[k].cpu(), cpu[k], atol=1e-4, rtol=1e-4)


def test_autocast_bfloat16_is_finite_and_close():
    """Half-precision offset predictors under autocast; the deformable sampling itself runs in fp32."""
    torch.manual_seed(0)
    fpn = DeformableFPN()
    with torch.no_grad():
        for m in fpn.modules():
            if isinstance(m, torch.nn.Conv2d) and not m.weight.any():
                m.weight.normal_(0, 0.05)
    x = torch.rand(2, 3, 32, 32)
    with torch.no_grad():
        full = fpn(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            half = fpn(x)
    for k in full:
        assert half[k].isfinite().all()
        assert (half[k].float() - full[k]).abs().mean() < 0.05 * full[k].abs().mean()
