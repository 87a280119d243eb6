"""gcmvs.ops.deform_conv2d / deform_conv2d_gather against torchvision.ops.deform_conv2d and plain conv2d.

Float comparisons (error model): float64 gathers and sums of ≤ 10² terms of O(1) values against
float64 references: ≲ 1e-14, below atol 1e-12; gradcheck uses float64 finite differences of step 1e-6
(truncation ~1e-12, rounding ~1e-10 per entry) against atol 1e-7."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
import torch.nn.functional as F
import torchvision

from gcmvs.ops import deform_conv, deform_conv2d, deform_conv2d_gather

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
NAMES = ("input", "offset", "weight", "bias", "mask")


def out_size(size, k, stride, padding, dilation):
    return (size + 2 * padding - dilation * (k - 1) - 1) // stride + 1


def make_case(
    *,
    b=2,
    cin=4,
    cout=6,
    h=11,
    w=10,
    k=(3, 3),
    stride=(1, 1),
    padding=(1, 1),
    dilation=(1, 1),
    offset_groups=2,
    groups=2,
    mask=True,
    bias=True,
    dtype=torch.float64,
    seed=0,
):
    """Random tensors; offsets mix N(0, 2), integers (landing on pixel centres) and large values (±(H+2))."""
    g = torch.Generator().manual_seed(seed)
    ho = out_size(h, k[0], stride[0], padding[0], dilation[0])
    wo = out_size(w, k[1], stride[1], padding[1], dilation[1])
    taps = k[0] * k[1]
    shape = (b, 2 * offset_groups * taps, ho, wo)
    offset = 2 * torch.randn(shape, generator=g, dtype=dtype)
    pick = torch.rand(shape, generator=g)
    integer = torch.randint(-(h + 2), h + 3, shape, generator=g).to(dtype)
    large = (2 * torch.rand(shape, generator=g, dtype=dtype) - 1) * (h + 2)
    offset = torch.where(pick < 0.25, integer, torch.where(pick > 0.85, large, offset))
    tensors = {
        "input": torch.randn(b, cin, h, w, generator=g, dtype=dtype),
        "offset": offset,
        "weight": torch.randn(cout, cin // groups, *k, generator=g, dtype=dtype),
        "bias": torch.randn(cout, generator=g, dtype=dtype) if bias else None,
        "mask": torch.rand(b, offset_groups * taps, ho, wo, generator=g, dtype=dtype) if mask else None,
    }
    return tensors, {"stride": stride, "padding": padding, "dilation": dilation}


def run(fn, tensors, kwargs, grad_names=NAMES, device="cpu", seed=1):
    """Output and the gradients of `grad_names` for a fixed random output gradient."""
    ts = {
        n: None if t is None else t.detach().to(device).requires_grad_(n in grad_names)
        for n, t in tensors.items()
    }
    out = fn(ts["input"], ts["offset"], ts["weight"], ts["bias"], mask=ts["mask"], **kwargs)
    if out.requires_grad:
        grad_out = torch.randn(out.shape, generator=torch.Generator().manual_seed(seed), dtype=out.dtype)
        out.backward(grad_out.to(device))
    grads = {n: ts[n].grad for n in grad_names if ts[n] is not None}
    return out.detach(), grads


def rel_err(a, b):
    a, b = a.double().cpu(), b.double().cpu()
    return ((a - b).abs().max() / b.abs().max().clamp_min(1e-12)).item() if b.numel() else 0.0


def assert_same(tensors, kwargs, tol=1e-6, grad_names=NAMES, device="cpu"):
    """deform_conv2d_gather vs torchvision: output and gradients within relative error `tol` (of the max)."""
    fn, ref = deform_conv2d_gather, torchvision.ops.deform_conv2d
    out, grads = run(fn, tensors, kwargs, grad_names, device)
    ref_out, ref_grads = run(ref, tensors, kwargs, grad_names, device)
    assert out.shape == ref_out.shape
    assert rel_err(out, ref_out) <= tol, f"output: {rel_err(out, ref_out):.2e}"
    assert grads.keys() == ref_grads.keys()
    for name in grads:
        assert grads[name] is not None and grads[name].shape == ref_grads[name].shape, name
        err = rel_err(grads[name], ref_grads[name])
        assert err <= tol, f"grad {name}: {err:.2e}"


GEOMETRIES = list(itertools.product((1, 2), (3, 5), (0, 1, 2), (1, 2)))  # stride, kernel, padding, dilation


@pytest.mark.parametrize("stride,k,padding,dilation", GEOMETRIES)
def test_matches_torchvision_float64(stride, k, padding, dilation):
    seed = stride * 100 + k * 10 + padding + dilation
    tensors, kwargs = make_case(
        k=(k, k),
        stride=(stride, stride),
        padding=(padding, padding),
        dilation=(dilation, dilation),
        seed=seed,
    )
    assert_same(tensors, kwargs)


@pytest.mark.parametrize(
    "mask,bias,offset_groups,groups",
    [
        (False, False, 1, 1),
        (True, False, 1, 1),
        (False, True, 2, 1),
        (True, True, 1, 2),
        (True, True, 4, 2),
        (True, True, 2, 4),
        (False, True, 4, 4),
    ],
)
def test_matches_torchvision_mask_bias_groups(mask, bias, offset_groups, groups):
    tensors, kwargs = make_case(
        cin=8, cout=8, mask=mask, bias=bias, offset_groups=offset_groups, groups=groups
    )
    assert_same(tensors, kwargs)


def test_matches_torchvision_asymmetric_geometry():
    tensors, kwargs = make_case(k=(3, 5), stride=(1, 2), padding=(2, 1), dilation=(1, 2), h=9, w=13)
    assert_same(tensors, kwargs)


def test_int_and_pair_arguments_agree():
    tensors, kwargs = make_case(stride=(2, 2), padding=(1, 1), dilation=(2, 2))
    out_pair, _ = run(deform_conv2d_gather, tensors, kwargs, ())
    out_int, _ = run(deform_conv2d_gather, tensors, {"stride": 2, "padding": 1, "dilation": 2}, ())
    assert torch.equal(out_pair, out_int)


def test_exact_integer_and_border_positions():
    """Samples exactly on pixel centres, half pixels and the borders -1 / 0 / H-1 / H (one-sided
    derivatives)."""
    b, c, h, w = 2, 4, 6, 7
    g = torch.Generator().manual_seed(3)
    targets_y = torch.tensor([-2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 2.0, h - 1.5, h - 1.0, h - 0.5, h, h + 0.5])
    targets_x = torch.tensor([-2.0, -1.0, -0.5, 0.0, 3.0, 3.5, w - 1.0, w - 0.5, w, w + 1.0])
    ky, kx = torch.meshgrid(torch.arange(3), torch.arange(3), indexing="ij")
    base_y = torch.arange(h).view(1, h, 1) - 1 + ky.reshape(9, 1, 1)  # padding 1, stride 1
    base_x = torch.arange(w).view(1, 1, w) - 1 + kx.reshape(9, 1, 1)
    y = targets_y[torch.randint(len(targets_y), (b, 9, h, w), generator=g)]
    x = targets_x[torch.randint(len(targets_x), (b, 9, h, w), generator=g)]
    offset = torch.stack((y - base_y, x - base_x), 2).reshape(b, 18, h, w).double()
    tensors = {
        "input": torch.randn(b, c, h, w, generator=g, dtype=torch.float64),
        "offset": offset,
        "weight": torch.randn(5, c, 3, 3, generator=g, dtype=torch.float64),
        "bias": torch.randn(5, generator=g, dtype=torch.float64),
        "mask": torch.rand(b, 9, h, w, generator=g, dtype=torch.float64),
    }
    kwargs = {"padding": (1, 1)}
    assert_same(tensors, kwargs)
    # and as float32: positions are exact there too, so the same corners and one-sided derivatives
    assert_same({n: t.float() for n, t in tensors.items()}, kwargs, tol=1e-5)


def naive_deform_conv2d(x, offset, weight, bias, mask, stride, padding, dilation):
    """Loop-by-loop float64 reference: zero-extended bilinear sampling, per tap and offset group."""
    b, cin, h, w = x.shape
    cout, cw, kh, kw = weight.shape
    groups, offset_groups = cin // cw, offset.shape[1] // (2 * kh * kw)
    ho, wo = offset.shape[2:]

    def pixel(n, c, yy, xx):
        return float(x[n, c, yy, xx]) if 0 <= yy < h and 0 <= xx < w else 0.0

    out = torch.zeros(b, cout, ho, wo, dtype=torch.float64)
    for n, o, i, j in itertools.product(range(b), range(cout), range(ho), range(wo)):
        total = float(bias[o]) if bias is not None else 0.0
        for c_local, ty, tx in itertools.product(range(cw), range(kh), range(kw)):
            c = (o // (cout // groups)) * cw + c_local
            g, tap = c // (cin // offset_groups), ty * kw + tx
            ch = 2 * (g * kh * kw + tap)
            y = i * stride[0] - padding[0] + ty * dilation[0] + float(offset[n, ch, i, j])
            xq = j * stride[1] - padding[1] + tx * dilation[1] + float(offset[n, ch + 1, i, j])
            y0, x0 = math.floor(y), math.floor(xq)
            ly, lx = y - y0, xq - x0
            value = (1 - ly) * ((1 - lx) * pixel(n, c, y0, x0) + lx * pixel(n, c, y0, x0 + 1)) + ly * (
                (1 - lx) * pixel(n, c, y0 + 1, x0) + lx * pixel(n, c, y0 + 1, x0 + 1)
            )
            if mask is not None:
                value *= float(mask[n, g * kh * kw + tap, i, j])
            total += float(weight[o, c_local, ty, tx]) * value
        out[n, o, i, j] = total
    return out


def test_matches_naive_reference():
    tensors, kwargs = make_case(
        b=1,
        cin=4,
        cout=4,
        h=5,
        w=6,
        k=(3, 2),
        stride=(2, 1),
        padding=(1, 2),
        dilation=(1, 2),
        offset_groups=2,
        groups=2,
        seed=7,
    )
    t = tensors
    out = deform_conv2d_gather(t["input"], t["offset"], t["weight"], t["bias"], mask=t["mask"], **kwargs)
    ref = naive_deform_conv2d(t["input"], t["offset"], t["weight"], t["bias"], t["mask"], **kwargs)
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)


def test_zero_offsets_equal_grouped_conv2d():
    tensors, kwargs = make_case(
        cin=6,
        cout=4,
        k=(3, 5),
        stride=(2, 1),
        padding=(1, 2),
        dilation=(2, 1),
        offset_groups=3,
        groups=2,
        mask=False,
    )
    t = tensors
    out = deform_conv2d_gather(t["input"], torch.zeros_like(t["offset"]), t["weight"], t["bias"], **kwargs)
    ref = F.conv2d(t["input"], t["weight"], t["bias"], groups=2, **kwargs)
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)
    # a mask of c scales the convolution without the bias
    zero = torch.zeros_like(t["offset"])
    mask = torch.full((zero.shape[0], zero.shape[1] // 2, *out.shape[2:]), 0.25, dtype=out.dtype)
    out = deform_conv2d_gather(t["input"], zero, t["weight"], None, mask=mask, **kwargs)
    torch.testing.assert_close(
        out, 0.25 * F.conv2d(t["input"], t["weight"], groups=2, **kwargs), rtol=0, atol=1e-12
    )


def test_integer_shift_equals_conv2d_of_shifted_input():
    """Offsets (dy, dx) = (1, -2) everywhere: tap (i, j) of output (y, x) reads input[y + i, x + j - 3]."""
    g = torch.Generator().manual_seed(4)
    x = torch.randn(2, 3, 8, 9, generator=g, dtype=torch.float64)
    weight = torch.randn(4, 3, 3, 3, generator=g, dtype=torch.float64)
    offset = torch.tensor([1.0, -2.0], dtype=torch.float64).repeat(9).view(1, 18, 1, 1).expand(2, 18, 8, 9)
    shifted = F.pad(x, (3, 0, 0, 2))[..., :-1]  # shifted[u, v] = input[u, v - 3], zero outside
    torch.testing.assert_close(
        deform_conv2d_gather(x, offset, weight, padding=1), F.conv2d(shifted, weight), rtol=0, atol=1e-12
    )


@pytest.mark.parametrize("grad_names", [("offset",), ("mask",), ("input", "weight"), ("offset", "bias"), ()])
def test_partial_gradients(grad_names):
    tensors, kwargs = make_case(stride=(2, 2))
    assert_same(tensors, kwargs, grad_names=grad_names)


def test_chunked_rows(monkeypatch):
    """Many chunks with a ragged last one give the same result as torchvision."""
    tensors, kwargs = make_case(b=2, h=7, w=5, cin=4, offset_groups=2)  # 70 output rows
    bytes_per_row = 9 * 2 * 4 * 2 * 8  # taps · offset groups · 4 corners · channels per group · float64
    monkeypatch.setattr(deform_conv, "_CHUNK_BYTES", 8 * bytes_per_row)
    assert_same(tensors, kwargs)


@pytest.mark.parametrize("mask", [True, False])
def test_no_grad_forward_in_row_blocks(monkeypatch, mask):
    """Without gradients the sample plan is built per block of output rows of one sample: blocks of two rows
    (the last one ragged) at stride 2 give torchvision's output, with and without a mask."""
    tensors, kwargs = make_case(b=3, h=11, w=9, stride=(2, 1), mask=mask)  # 6 output rows per sample
    # 64 bytes per sample of the plan: two output rows of 9 pixels · 9 taps · 2 offset groups per block
    monkeypatch.setattr(deform_conv, "_PLAN_BYTES", 64 * 9 * 2 * 9 * 2)
    assert_same(tensors, kwargs, grad_names=())


def test_backward_is_deterministic():
    tensors, kwargs = make_case(offset_groups=1, groups=1)
    first, second = run(deform_conv2d_gather, tensors, kwargs), run(deform_conv2d_gather, tensors, kwargs)
    assert torch.equal(first[0], second[0])
    assert all(torch.equal(first[1][n], second[1][n]) for n in first[1])


def test_gradcheck():
    tensors, kwargs = make_case(
        b=1, cin=2, cout=2, h=4, w=5, offset_groups=2, groups=2, stride=(2, 1), seed=5
    )
    tensors["offset"] = 0.7 * torch.randn(
        tensors["offset"].shape, dtype=torch.float64, generator=torch.Generator().manual_seed(6)
    )
    args = [tensors[n].clone().requires_grad_() for n in NAMES]

    def fn(x, offset, weight, bias, mask):
        return deform_conv2d_gather(x, offset, weight, bias, mask=mask, **kwargs)

    assert torch.autograd.gradcheck(fn, args, eps=1e-6, atol=1e-7)


def test_float32_matches_torchvision():
    tensors, kwargs = make_case(
        b=2, cin=8, cout=8, h=16, w=20, offset_groups=1, groups=1, dtype=torch.float32
    )
    assert_same(tensors, kwargs, tol=2e-5)


def test_noncontiguous_inputs():
    """Offsets and mask as channel slices of one conv output (as the DCN layers make them), channels-last
    input."""
    tensors, kwargs = make_case(offset_groups=1, groups=1)
    b, _, ho, wo = tensors["offset"].shape
    joint = torch.randn(b, 27, ho, wo, dtype=torch.float64)
    tensors["offset"], mask_logits = joint.split([18, 9], dim=1)
    tensors["mask"] = mask_logits.sigmoid()
    tensors["input"] = tensors["input"].contiguous(memory_format=torch.channels_last)
    assert not tensors["offset"].is_contiguous()
    out, _ = run(deform_conv2d_gather, tensors, kwargs, ())
    ref, _ = run(torchvision.ops.deform_conv2d, tensors, kwargs, ())
    assert rel_err(out, ref) <= 1e-12


def test_empty_batch():
    tensors, kwargs = make_case(b=0)
    out, grads = run(deform_conv2d_gather, tensors, kwargs)
    assert out.shape == (0, 6, 11, 10)
    assert grads["weight"].abs().sum() == 0 and grads["offset"].shape == tensors["offset"].shape


def test_cpu_dispatches_to_gather_implementation():
    tensors, kwargs = make_case()
    t = {n: v.requires_grad_() if v is not None else None for n, v in tensors.items()}
    out = deform_conv2d(t["input"], t["offset"], t["weight"], t["bias"], mask=t["mask"], **kwargs)
    assert type(out.grad_fn).__name__ == "_DeformConvBackward"


@pytest.mark.parametrize(
    "change,message",
    [
        ({"offset": torch.zeros(2, 17, 11, 10)}, "offset has 17 channels"),
        ({"offset": torch.zeros(2, 36, 11, 10)}, "offset groups do not divide"),
        ({"offset": torch.zeros(2, 18, 10, 10)}, "offset .* must be"),
        ({"mask": torch.zeros(2, 8, 11, 10)}, "mask .* must be"),
        ({"bias": torch.zeros(5)}, "bias .* must be"),
        ({"weight": torch.zeros(6, 2, 3, 3)}, "does not define groups"),
        ({"input": torch.zeros(2, 3, 11)}, "input must be 4-D"),
        ({"offset": torch.zeros(2, 18, 11, 10, dtype=torch.float64)}, "offset is torch.float64"),
        ({"stride": 0}, "stride must be"),
        ({"padding": (1, 1, 1)}, "padding must be"),
        ({"input": torch.zeros(2, 3, 1, 1), "padding": 0}, "empty output"),
    ],
)
def test_bad_input_raises(change, message):
    args = {
        "input": torch.zeros(2, 3, 11, 10),
        "offset": torch.zeros(2, 18, 11, 10),
        "weight": torch.zeros(6, 3, 3, 3),
        "bias": torch.zeros(6),
        "mask": torch.zeros(2, 9, 11, 10),
        "padding": 1,
        "stride": 1,
    }
    args.update(change)
    for fn in (deform_conv2d, deform_conv2d_gather):
        with pytest.raises(ValueError, match=message):
            fn(
                args["input"],
                args["offset"],
                args["weight"],
                args["bias"],
                stride=args["stride"],
                padding=args["padding"],
                mask=args["mask"],
            )


@cuda
def test_cuda_gather_matches_torchvision_cuda():
    tensors, kwargs = make_case(stride=(2, 1), offset_groups=2, groups=2)
    assert_same(tensors, kwargs, device="cuda")
    tensors32 = {n: None if t is None else t.float() for n, t in tensors.items()}
    assert_same(tensors32, kwargs, tol=2e-5, device="cuda")


@cuda
def test_cuda_dispatches_to_torchvision_and_matches_cpu():
    tensors, kwargs = make_case()
    out_cuda, grads_cuda = run(deform_conv2d, tensors, kwargs, device="cuda")
    out_cpu, grads_cpu = run(deform_conv2d, tensors, kwargs)
    assert rel_err(out_cuda, out_cpu) <= 1e-6
    for name in grads_cpu:
        assert rel_err(grads_cuda[name], grads_cpu[name]) <= 1e-6, name
    t = {n: None if v is None else v.cuda().requires_grad_() for n, v in tensors.items()}
    out = deform_conv2d(t["input"], t["offset"], t["weight"], t["bias"], mask=t["mask"], **kwargs)
    assert type(out.grad_fn).__name__ != "_DeformConvBackward"
