"""Weight-standardised convolutions and conv+GN+ReLU blocks against their formulas.

Float comparisons (error model): float64 results against float64 references round ~10–10³ times at
eps ≈ 2.2e-16 relative to O(1)–O(10³) magnitudes, ≲ 1e-13 relative, below the 1e-12 … 1e-9 tolerances
used; float32 comparisons carry their own comment.
``assert_close`` defaults (float64: rtol 1e-7, atol 1e-7) on float64 convolutions are far above their
~1e-15 error."""

import math

import pytest
import torch
import torch.nn.functional as F

from gcmvs.models.layers import (
    Conv3d,
    ConvGNReLU,
    ConvTranspose3d,
    GroupNorm,
    WSConv2d,
    WSConv3d,
    WSConvTranspose3d,
    channels_last_3d,
    conv2d_gn_relu,
    conv3d_gn_relu,
    deconv3d_gn_relu,
    is_channels_last,
    standardize_weight,
)


def naive_standardize(w: torch.Tensor, dim: int, eps: float = 1e-5) -> torch.Tensor:
    """Float64 loop over the slices of ``dim``: (w − mean) / (unbiased std + eps)."""
    w = w.double()
    out = torch.empty_like(w)
    for i in range(w.shape[dim]):
        s = w.select(dim, i)
        vals = s.flatten().tolist()
        mean = sum(vals) / len(vals)
        std = math.sqrt(sum((v - mean) ** 2 for v in vals) / (len(vals) - 1))
        out.select(dim, i).copy_((s - mean) / (std + eps))
    return out


@pytest.mark.float_sensitive
@pytest.mark.parametrize("shape,dim", [((8, 3, 3, 3), 0), ((16, 8, 3, 3, 3), 0), ((4, 6, 3, 3, 3), 1)])
def test_standardize_weight_matches_formula(shape, dim):
    torch.manual_seed(0)
    w = torch.randn(shape) * 0.3 + 0.1
    got = standardize_weight(w, dim)
    assert got.dtype == w.dtype and got.shape == w.shape
    # Error model: float32 mean and std over n ≤ 216 entries (random-walk rounding ~√n·eps ≈ 2e-6 relative),
    # then (w − mean)/std with |values| ≤ ~4: ~8e-6 at the worst entries ≤ 1e-5 + 1e-5·|y|.
    torch.testing.assert_close(got.double(), naive_standardize(w, dim), rtol=1e-5, atol=1e-5)


def test_standardize_weight_eps_is_added_to_the_std():
    # values ±a with unbiased std a·√2 = 1e-5 = eps: eps on the std halves the result (±1/(2√2)),
    # eps under the square root would give ≈ ±0.002
    a = 1e-5 / math.sqrt(2)
    got = standardize_weight(torch.tensor([[-a, a]], dtype=torch.float64), 0)
    expected = torch.tensor([[-1.0, 1.0]], dtype=torch.float64) / (2 * math.sqrt(2))
    torch.testing.assert_close(got, expected, rtol=1e-9, atol=0)


def test_ws_conv2d_and_conv3d_use_standardised_weight():
    torch.manual_seed(1)
    c2 = WSConv2d(3, 8, 3, padding=1, bias=False).double()
    x2 = torch.randn(2, 3, 7, 9, dtype=torch.float64)
    ref2 = F.conv2d(x2, naive_standardize(c2.weight.detach(), 0), padding=1)
    torch.testing.assert_close(c2(x2), ref2)

    c3 = WSConv3d(4, 6, 3, stride=2, padding=1, bias=False).double()
    x3 = torch.randn(1, 4, 6, 8, 10, dtype=torch.float64)
    ref3 = F.conv3d(x3, naive_standardize(c3.weight.detach(), 0), stride=2, padding=1)
    torch.testing.assert_close(c3(x3), ref3)


@pytest.mark.parametrize("ws_per_output,dim", [(False, 0), (True, 1)])
def test_ws_conv_transpose3d_standardises_per_input_channel_by_default(ws_per_output, dim):
    torch.manual_seed(2)
    conv = WSConvTranspose3d(
        6, 4, 3, stride=2, padding=1, output_padding=1, bias=False, ws_per_output=ws_per_output
    ).double()
    x = torch.randn(1, 6, 2, 3, 4, dtype=torch.float64)
    w = naive_standardize(conv.weight.detach(), dim)
    ref = F.conv_transpose3d(x, w, stride=2, padding=1, output_padding=1)
    out = conv(x)
    assert out.shape == (1, 4, 4, 6, 8)
    torch.testing.assert_close(out, ref)


def test_transpose_variants_differ():
    torch.manual_seed(3)
    a = WSConvTranspose3d(6, 4, 3, stride=2, padding=1, output_padding=1, bias=False)
    b = WSConvTranspose3d(6, 4, 3, stride=2, padding=1, output_padding=1, bias=False, ws_per_output=True)
    b.load_state_dict(a.state_dict())
    x = torch.randn(1, 6, 2, 2, 2)
    assert (a(x) - b(x)).abs().max() > 1e-3


def test_gradient_flows_through_standardisation():
    torch.manual_seed(4)
    conv = WSConv3d(2, 4, 3, padding=1, bias=False).double()
    x = torch.randn(1, 2, 3, 4, 5, dtype=torch.float64)
    assert torch.autograd.gradcheck(
        lambda w: F.conv3d(x, standardize_weight(w, 0), padding=1),
        (conv.weight.detach().clone().requires_grad_(),),
    )


def test_blocks_layout_and_behaviour():
    torch.manual_seed(5)
    b2 = conv2d_gn_relu(32, 32, kernel_size=1)
    assert isinstance(b2, ConvGNReLU) and isinstance(b2.conv, WSConv2d)
    assert set(b2.state_dict()) == {"conv.weight", "gn.weight", "gn.bias"}
    assert b2.gn.num_groups == 4 and b2.conv.bias is None
    y = b2(torch.randn(2, 32, 5, 6))
    assert y.shape == (2, 32, 5, 6) and (y >= 0).all()

    plain = conv3d_gn_relu(1, 8, kernel_size=1, weight_std=False)
    assert type(plain.conv) is torch.nn.Conv3d
    x = torch.randn(2, 1, 4, 5, 6)
    ref = F.relu(F.group_norm(F.conv3d(x, plain.conv.weight), 4, plain.gn.weight, plain.gn.bias))
    torch.testing.assert_close(plain(x), ref)

    b3 = conv3d_gn_relu(8, 16, stride=2)
    assert b3(torch.randn(1, 8, 8, 8, 8)).shape == (1, 16, 4, 4, 4)
    d3 = deconv3d_gn_relu(16, 8)
    assert isinstance(d3.conv, WSConvTranspose3d) and not d3.conv.ws_per_output
    assert d3(torch.randn(1, 16, 2, 3, 4)).shape == (1, 8, 4, 6, 8)


def test_kaiming_uniform_init():
    torch.manual_seed(6)
    block = conv3d_gn_relu(16, 32)
    w = block.conv.weight.detach()
    bound = math.sqrt(6.0 / (16 * 27))  # gain sqrt(2) for ReLU, fan_in = in·k³
    assert w.abs().max() <= bound
    assert abs(w.var().item() - bound**2 / 3) < 0.1 * bound**2 / 3
    assert torch.equal(block.gn.weight, torch.ones(32)) and torch.equal(block.gn.bias, torch.zeros(32))


@pytest.mark.parametrize(
    "stride,padding,dilation,planes", [(1, 1, 1, 8), (2, 1, 1, 8), (1, 2, 2, 9), (2, 0, 1, 7), (1, 1, 1, 1)]
)
def test_conv3d_float32_cpu_path_matches_float64(stride, padding, dilation, planes):
    """Conv3d's oneDNN path (one sample: two halves of the output planes as a batch, even or odd plane counts)
    gives the float64 convolution's output and gradients.

    Error model: float32 sums of 3·27 products of O(1) terms, relative error ~1e-7 of the largest value; 1e-5
    leaves a wide margin while a wrong slab (a shifted or missing plane) changes values by O(1)."""
    g = torch.Generator().manual_seed(7)
    conv = Conv3d(3, 4, 3, stride, padding, dilation, bias=True)
    x = torch.randn(1, 3, planes, 7, 6, generator=g, requires_grad=True)
    x64 = x.detach().double().requires_grad_()
    w64 = conv.weight.detach().double().requires_grad_()
    y = conv(x)
    y64 = F.conv3d(x64, w64, conv.bias.detach().double(), stride, padding, dilation)
    grad = torch.randn(y64.shape, generator=g, dtype=torch.float64)
    y.backward(grad.float())
    y64.backward(grad)
    for ours, ref in ((y, y64), (x.grad, x64.grad), (conv.weight.grad, w64.grad)):
        assert ours.shape == ref.shape
        assert (ours.double() - ref).abs().max() <= 1e-5 * ref.abs().max()


@pytest.mark.float_sensitive
@pytest.mark.parametrize("channels", [1, 8])
def test_channels_last_3d_layout(channels):
    """Channels-last strides (a view for one channel), the same values."""
    x = torch.randn(2, channels, 3, 4, 5)
    y = channels_last_3d(x)
    assert torch.equal(y, x) and y.stride() == (60 * channels, 1, 20 * channels, 5 * channels, channels)
    assert is_channels_last(y) == (channels > 1) and not is_channels_last(x)


def naive_group_norm(x: torch.Tensor, groups: int, weight, bias, eps: float) -> torch.Tensor:
    """Float64 loop over samples and groups: two-pass mean and (biased) variance, then the affine map."""
    x = x.double()
    out = torch.empty_like(x)
    size = x.shape[1] // groups
    for b in range(x.shape[0]):
        for g in range(groups):
            part = x[b, g * size : (g + 1) * size]
            mean = part.sum() / part.numel()
            var = ((part - mean) ** 2).sum() / part.numel()
            for c in range(g * size, (g + 1) * size):
                out[b, c] = (x[b, c] - mean) / torch.sqrt(var + eps) * weight[c] + bias[c]
    return out


@pytest.mark.float_sensitive
@pytest.mark.parametrize("dims", [2, 3])
def test_group_norm_channels_last_matches_float64(dims):
    """GroupNorm without gradients on a channels-last input of 0.4–0.5 M pixels with a large mean, which
    float32 running sums along the image get wrong; its layout is kept; with gradients, nn.GroupNorm's path.

    Error model: var_mean's per-channel statistics are accurate to ~1e-7 relative; normalised values are
    O(3), so ~1e-6 absolute; 1e-5 is the bound. PyTorch's own channels-last kernel misses it here (measured
    ~1e-3), so the bound tells the two apart."""
    g = torch.Generator().manual_seed(5)
    gn = GroupNorm(4, 8)
    gn.weight.data = torch.rand(8, generator=g) + 0.5
    gn.bias.data = torch.randn(8, generator=g)
    shape = (2, 8, 16, 48, 64) if dims == 3 else (2, 8, 480, 512)
    offsets = (torch.arange(8.0) + 20).view(1, 8, *[1] * dims)
    x = torch.randn(shape, generator=g) * 3 + offsets
    ref = naive_group_norm(x, 4, gn.weight.double(), gn.bias.double(), gn.eps)
    layout = torch.channels_last_3d if dims == 3 else torch.channels_last
    xl = x.contiguous(memory_format=layout)
    with torch.no_grad():
        out = gn(xl)
    assert is_channels_last(out)
    assert (out.double() - ref).abs().max() <= 1e-5
    with_grad = gn(x.requires_grad_())
    assert with_grad.grad_fn is not None and (with_grad.double() - ref).abs().max() <= 1e-5


@pytest.mark.float_sensitive
@pytest.mark.parametrize("planes,bias,ws", [(1, False, True), (2, True, False), (5, False, False)])
def test_conv_transpose3d_channels_last_inference_matches_float64(planes, bias, ws):
    """Channels-last inference (oneDNN's transposed conv; for 1-2 planes PyTorch would use its im2col kernel)
    gives the float64 transposed convolution, in the channels-last layout; with gradients, PyTorch's path.

    Error model: float32 sums of ≤ 6·27 products of O(1) terms, relative error ~1e-7 of the largest value;
    1e-5 leaves a wide margin while a wrong tap or output padding changes values by O(1)."""
    g = torch.Generator().manual_seed(11)
    cls = WSConvTranspose3d if ws else ConvTranspose3d
    conv = cls(6, 4, 3, stride=2, padding=1, output_padding=1, bias=bias)
    x = torch.randn(2, 6, planes, 5, 7, generator=g)
    weight = standardize_weight(conv.weight, 0) if ws else conv.weight
    b64 = None if conv.bias is None else conv.bias.detach().double()
    ref = F.conv_transpose3d(x.double(), weight.detach().double(), b64, 2, 1, 1)
    with torch.no_grad():
        fast = conv(channels_last_3d(x))
    assert fast.shape == ref.shape and is_channels_last(fast)
    assert (fast.double() - ref).abs().max() <= 1e-5 * ref.abs().max()
    plain = conv(x.requires_grad_())
    assert plain.grad_fn is not None and (plain.double() - ref).abs().max() <= 1e-5 * ref.abs().max()
