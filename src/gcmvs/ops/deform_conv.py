"""Deformable convolution (DCNv1, and DCNv2 with a modulation mask) with the semantics of
``torchvision.ops.deform_conv2d``, and a fast implementation for the CPU.

Semantics (shared by both implementations). For output pixel ``(ho, wo)``, kernel tap ``(i, j)``
(``k = i·kw + j``) and offset group ``g``, the input channels of group ``g`` are sampled at

    y = ho·stride_h - pad_h + i·dil_h + offset[b, 2·(g·kh·kw + k),     ho, wo]
    x = wo·stride_w - pad_w + j·dil_w + offset[b, 2·(g·kh·kw + k) + 1, ho, wo]

by bilinear interpolation of the image extended with zeros (weights from ``floor``, so the derivative at an
integer position is the one-sided difference towards the next pixel), multiplied by
``mask[b, g·kh·kw + k, ho, wo]`` when a mask is given, and contracted with the weight as in a grouped
convolution.

:func:`deform_conv2d` runs torchvision's kernel on CUDA tensors and :func:`deform_conv2d_gather` everywhere
else. :func:`deform_conv2d_gather` is device-agnostic and can be called directly on any device.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
import torchvision
from torch import Tensor
from torch.autograd.function import once_differentiable

__all__ = ["corner_weights", "deform_conv2d", "deform_conv2d_gather", "padded_rows"]

# Output rows are processed in chunks whose largest temporary (the 4-corner input-gradient rows) is about this
# size: small enough to be recycled by the allocator and stay in cache, instead of full-size intermediates
# that are page-faulted on every call; large enough to keep the number of parallel regions (each a
# synchronisation point, costly on a busy machine) low.
_CHUNK_BYTES = 1 << 23
# Without gradients the sample plan (about 80 bytes per sample with its temporaries) is built for blocks of
# output rows of about this size instead of the whole layer, so that test-resolution inference stays bounded.
_PLAN_BYTES = 1 << 26


class _Geometry(NamedTuple):
    stride: tuple[int, int]
    padding: tuple[int, int]
    dilation: tuple[int, int]
    offset_groups: int
    weight_groups: int
    out_size: tuple[int, int]


def deform_conv2d(
    input: Tensor,
    offset: Tensor,
    weight: Tensor,
    bias: Tensor | None = None,
    stride: int | tuple[int, int] = 1,
    padding: int | tuple[int, int] = 0,
    dilation: int | tuple[int, int] = 1,
    mask: Tensor | None = None,
) -> Tensor:
    """Deformable convolution, a drop-in replacement for ``torchvision.ops.deform_conv2d``.

    Args:
        input: ``[B, Cin, H, W]``.
        offset: ``[B, 2·offset_groups·kh·kw, Ho, Wo]``: ``(dy, dx)`` per tap, taps row-major, groups outer.
        weight: ``[Cout, Cin / groups, kh, kw]``; ``groups = Cin / weight.shape[1]``.
        bias: ``[Cout]`` or None.
        stride, padding, dilation: int or ``(h, w)``.
        mask: ``[B, offset_groups·kh·kw, Ho, Wo]`` modulation (DCNv2) or None (DCNv1).

    Returns:
        ``[B, Cout, Ho, Wo]``, ``Ho = (H + 2·pad_h - dil_h·(kh - 1) - 1) // stride_h + 1`` (same for ``Wo``).

    CUDA tensors go to torchvision's kernel; all others to :func:`deform_conv2d_gather`.
    """
    geo = _check(input, offset, weight, bias, mask, stride, padding, dilation)
    if input.is_cuda:
        return torchvision.ops.deform_conv2d(
            input, offset, weight, bias, geo.stride, geo.padding, geo.dilation, mask
        )
    return _run(input, offset, mask, weight, bias, geo)


def deform_conv2d_gather(
    input: Tensor,
    offset: Tensor,
    weight: Tensor,
    bias: Tensor | None = None,
    stride: int | tuple[int, int] = 1,
    padding: int | tuple[int, int] = 0,
    dilation: int | tuple[int, int] = 1,
    mask: Tensor | None = None,
) -> Tensor:
    """:func:`deform_conv2d` built from batched bilinear sampling and one matrix product, on any device.

    The bilinear samples of every tap are gathered (``embedding_bag`` over the four corner rows of a
    zero-padded, channels-last copy of the input) into im2col columns ``[B·Ho·Wo, kh·kw·Cin]`` and multiplied
    by the weight. The backward pass is written out (a custom autograd function): it recomputes the columns
    chunk by chunk instead of storing them, and accumulates the input gradient once per sample for all four
    corners (serially on the CPU, so deterministically). Weight groups use one block-diagonal matrix product
    (``groups`` times the arithmetic of a dense one). First-order gradients only. Arguments, shapes and
    results as in :func:`deform_conv2d`.
    """
    geo = _check(input, offset, weight, bias, mask, stride, padding, dilation)
    return _run(input, offset, mask, weight, bias, geo)


def _pair(name: str, value, minimum: int) -> tuple[int, int]:
    pair = (value, value) if isinstance(value, int) else tuple(value)
    if len(pair) != 2 or not all(isinstance(v, int) and v >= minimum for v in pair):
        raise ValueError(
            f"deform_conv2d: {name} must be an int or a pair of ints >= {minimum}, got {value!r}"
        )
    return pair


def _check(
    input: Tensor,
    offset: Tensor,
    weight: Tensor,
    bias: Tensor | None,
    mask: Tensor | None,
    stride,
    padding,
    dilation,
) -> _Geometry:
    """Validate shapes, dtypes and devices; return the normalised geometry."""
    stride, padding, dilation = (
        _pair("stride", stride, 1),
        _pair("padding", padding, 0),
        _pair("dilation", dilation, 1),
    )
    for name, t in (("input", input), ("offset", offset), ("weight", weight)):
        if t.dim() != 4:
            raise ValueError(f"deform_conv2d: {name} must be 4-D, got shape {tuple(t.shape)}")
    if not input.is_floating_point():
        raise ValueError(f"deform_conv2d: input must be floating point, got {input.dtype}")
    for name, t in (("offset", offset), ("weight", weight), ("bias", bias), ("mask", mask)):
        if t is not None and (t.dtype != input.dtype or t.device != input.device):
            raise ValueError(
                f"deform_conv2d: {name} is {t.dtype} on {t.device}, input is {input.dtype} on "
                f"{input.device}; they must match"
            )
    b, cin, h, w = input.shape
    cout, cin_per_group, kh, kw = weight.shape
    if cin_per_group == 0 or cin % cin_per_group or cout % (cin // cin_per_group):
        raise ValueError(
            f"deform_conv2d: weight {tuple(weight.shape)} does not define groups for {cin} "
            f"input channels (weight.shape[1] must divide Cin, and Cin / weight.shape[1] must "
            f"divide Cout)"
        )
    k = kh * kw
    if offset.shape[1] == 0 or offset.shape[1] % (2 * k):
        raise ValueError(
            f"deform_conv2d: offset has {offset.shape[1]} channels, expected a positive "
            f"multiple of 2·kh·kw = {2 * k}"
        )
    offset_groups = offset.shape[1] // (2 * k)
    if cin % offset_groups:
        raise ValueError(f"deform_conv2d: {offset_groups} offset groups do not divide {cin} input channels")
    ho = (h + 2 * padding[0] - dilation[0] * (kh - 1) - 1) // stride[0] + 1
    wo = (w + 2 * padding[1] - dilation[1] * (kw - 1) - 1) // stride[1] + 1
    if ho <= 0 or wo <= 0:
        raise ValueError(
            f"deform_conv2d: input {h}×{w} with kernel {kh}×{kw}, padding {padding}, dilation "
            f"{dilation} gives an empty output ({ho}×{wo})"
        )
    if offset.shape[0] != b or tuple(offset.shape[2:]) != (ho, wo):
        raise ValueError(
            f"deform_conv2d: offset {tuple(offset.shape)} must be [{b}, {offset.shape[1]}, {ho}, {wo}]"
        )
    if mask is not None and tuple(mask.shape) != (b, offset_groups * k, ho, wo):
        raise ValueError(
            f"deform_conv2d: mask {tuple(mask.shape)} must be [{b}, {offset_groups * k}, {ho}, {wo}]"
        )
    if bias is not None and tuple(bias.shape) != (cout,):
        raise ValueError(f"deform_conv2d: bias {tuple(bias.shape)} must be [{cout}]")
    return _Geometry(stride, padding, dilation, offset_groups, cin // cin_per_group, (ho, wo))


def _sample_plan(
    offset: Tensor,
    size: tuple[int, int],
    kernel: tuple[int, int],
    geo: _Geometry,
    first: tuple[int, int] = (0, 0),
):
    """Where every sample reads the padded row table, and its bilinear factors.

    ``offset`` ``[B', 2·G·kh·kw, Ho', Wo]`` holds the output rows ``first[1]…`` of the samples ``first[0]…``
    (the whole layer by default). Samples are ordered ``(b, ho, wo, k, g)`` (N = B'·Ho'·Wo·kh·kw·G), so that
    each output pixel's samples are consecutive and its im2col row is ``(k, cin)``.

    Returns:
        tl: ``[N]`` long, row of the top-left corner in the table of :func:`padded_rows`.
        frac: ``[4, N]`` rows ``(1 - ly, ly, 1 - lx, lx)`` (fractional position ``ly, lx``); zero for samples
        whose four corners are all outside the image, so they contribute nothing, in value and gradient.
        One contiguous row per factor keeps the per-sample arithmetic vectorised.
    """
    b, _, ho, wo = offset.shape
    h, w = size
    (kh, kw), groups = kernel, geo.offset_groups
    k = kh * kw
    dev, dt = offset.device, offset.dtype
    shape = (b, ho, wo, k, groups)
    off = offset.reshape(b, groups, k, 2, ho, wo).permute(3, 0, 4, 5, 2, 1)  # [2, *shape]
    tap_y = (torch.arange(kh, device=dev) * geo.dilation[0]).repeat_interleave(kw)
    tap_x = (torch.arange(kw, device=dev) * geo.dilation[1]).repeat(kh)
    base_y = ((torch.arange(ho, device=dev) + first[1]) * geo.stride[0] - geo.padding[0]).view(ho, 1) + tap_y
    base_x = (torch.arange(wo, device=dev) * geo.stride[1] - geo.padding[1]).view(wo, 1) + tap_x
    # integer base + offset: one rounding, exactly as torchvision forms the position
    y = torch.add(off[0], base_y.to(dt).view(ho, 1, k, 1), out=offset.new_empty(shape))
    x = torch.add(off[1], base_x.to(dt).view(1, wo, k, 1), out=offset.new_empty(shape))
    y0, x0 = y.floor(), x.floor()
    # floor in [-1, size - 1] keeps all four corners inside the one-pixel zero border
    outside = ~((y0 >= -1) & (y0 <= h - 1) & (x0 >= -1) & (x0 <= w - 1))
    frac = offset.new_empty(4, *shape)
    hy, ly, hx, lx = frac
    torch.sub(y, y0, out=ly).masked_fill_(outside, 0)
    torch.sub(x, x0, out=lx).masked_fill_(outside, 0)
    torch.neg(ly, out=hy).add_(1).masked_fill_(outside, 0)
    torch.neg(lx, out=hx).add_(1).masked_fill_(outside, 0)
    # clamp after the cast: far-away (or non-finite) positions still index inside the table
    row = y0.long().add_(1).clamp_(0, h)
    col = x0.long().add_(1).clamp_(0, w)
    tl = torch.add(col, row, alpha=w + 2)
    tl += ((torch.arange(b, device=dev) + first[0]) * ((h + 2) * (w + 2))).view(b, 1, 1, 1, 1)
    if groups > 1:
        tl = tl * groups + torch.arange(groups, device=dev)
    return tl.view(-1), frac.view(4, -1)


def padded_rows(input: Tensor, groups: int, border: int = 1) -> Tensor:
    """``[B, C, H, W]`` -> ``[B·(H+2·border)·(W+2·border)·groups, C/groups]``: channels-last rows with a zero
    border."""
    b, c, h, w = input.shape
    table = input.new_empty(b, h + 2 * border, w + 2 * border, c)
    table[:, border:-border, border:-border] = input.permute(0, 2, 3, 1)
    for rows in (slice(None, border), slice(-border, None)):  # zero only the border
        table[:, rows] = 0
        table[:, :, rows] = 0
    return table.view(-1, c // groups)


def _corner_shifts(width: int, groups: int, border: int = 1) -> list[int]:
    """Table-row offsets of the corners (y0, x0), (y0, x1), (y1, x0), (y1, x1) from the top-left one."""
    row = width + 2 * border
    return [0, groups, row * groups, (row + 1) * groups]


def _chunks(rows: int, bytes_per_row: int):
    """``(start, end)`` ranges of at most ``_CHUNK_BYTES // bytes_per_row`` (at least 1) rows."""
    step = max(1, _CHUNK_BYTES // bytes_per_row)
    return ((s, min(rows, s + step)) for s in range(0, rows, step))


def _sample_order(mask: Tensor, groups: int) -> Tensor:
    """``[B, G·kh·kw, Ho, Wo]`` mask -> ``[N]`` in the sample order ``(b, ho, wo, k, g)``."""
    b, gk, ho, wo = mask.shape
    return mask.reshape(b, groups, gk // groups, ho, wo).permute(0, 3, 4, 2, 1).reshape(-1)


def _contract(
    table: Tensor,
    tl: Tensor,
    weights,
    shifts: list[int],
    wmat: Tensor,
    bias: Tensor | None,
    kg: int,
    out: Tensor,
    pixels_last: bool = True,
) -> None:
    """Gather the im2col rows of the planned samples chunk by chunk and multiply them by ``wmat``.

    Args:
        table, tl, wmat: as in :meth:`_DeformConv.forward`; ``weights(n0, n1)``: the ``[n1 - n0, 4]`` corner
            weights of samples ``n0…n1``; ``shifts``: :func:`_corner_shifts` of the table; ``kg``: samples
            per output pixel (kh·kw·G).
        out: receives the output pixels of the plan, ``[pixels, Cout]`` or (``pixels_last=False``)
            ``[Cout, pixels]``, the product then taken transposed.
    """
    width = wmat.shape[0]
    shifts = tl.new_tensor(shifts)
    pixels = out.shape[0] if pixels_last else out.shape[1]
    wmat_t = None if pixels_last else wmat.t()
    bias_t = None if pixels_last or bias is None else bias[:, None]
    for s, e in _chunks(pixels, kg * 4 * table.shape[1] * table.element_size()):
        n0, n1 = s * kg, e * kg
        cols = F.embedding_bag(
            tl[n0:n1, None] + shifts, table, mode="sum", per_sample_weights=weights(n0, n1)
        ).view(e - s, width)
        if pixels_last and bias is None:
            torch.mm(cols, wmat, out=out[s:e])
        elif pixels_last:
            torch.addmm(bias, cols, wmat, out=out[s:e])
        elif bias is None:
            torch.mm(wmat_t, cols.t(), out=out[:, s:e])
        else:
            torch.addmm(bias_t, wmat_t, cols.t(), out=out[:, s:e])


def _run(input, offset, mask, weight, bias, geo: _Geometry) -> Tensor:
    """The autograd function where a gradient is to be recorded, else the forward pass alone (grad mode off,
    or nothing requires a gradient): an autograd function cannot tell, as its ``needs_input_grad`` ignores
    the grad mode."""
    if torch.is_grad_enabled() and any(
        t is not None and t.requires_grad for t in (input, offset, mask, weight, bias)
    ):
        return _DeformConv.apply(input, offset, mask, weight, bias, geo)
    return _forward_no_grad(input, offset, mask, weight, bias, geo)


def _weight_matrix(weight: Tensor, wgroups: int) -> Tensor:
    """``[Cout, Cin/groups, kh, kw]`` -> ``[kh·kw·Cin, Cout]``, block-diagonal over weight groups, rows in the
    im2col order (k, cin)."""
    cout, cw, kh, kw = weight.shape
    eye = torch.eye(wgroups, dtype=weight.dtype, device=weight.device)
    wmat = torch.einsum("gock,gh->kgcho", weight.reshape(wgroups, cout // wgroups, cw, kh * kw), eye)
    return wmat.reshape(kh * kw * cw * wgroups, cout)


class _DeformConv(torch.autograd.Function):
    @staticmethod
    def forward(ctx, input, offset, mask, weight, bias, geo):
        b, cin, h, w = input.shape
        cout, cw, kh, kw = weight.shape
        groups, (ho, wo) = geo.offset_groups, geo.out_size
        kg = kh * kw * groups  # samples per output pixel
        wmat = _weight_matrix(weight, geo.weight_groups)
        out = input.new_empty(b, ho, wo, cout)
        table = padded_rows(input, groups)
        tl, frac = _sample_plan(offset, (h, w), (kh, kw), geo)
        m = None if mask is None else _sample_order(mask, groups)

        def weights(n0, n1):
            return corner_weights(frac[:, n0:n1], None if m is None else m[n0:n1])

        _contract(table, tl, weights, _corner_shifts(w, groups), wmat, bias, kg, out.view(-1, cout))
        ctx.save_for_backward(table, tl, frac, m, wmat)
        ctx.shapes = (input.shape, weight.shape, geo)
        return out.permute(0, 3, 1, 2).contiguous()

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        table, tl, frac, m, wmat = ctx.saved_tensors
        (b, cin, h, w), (cout, cw, kh, kw), geo = ctx.shapes
        groups, wgroups, (ho, wo) = geo.offset_groups, geo.weight_groups, geo.out_size
        k, cg = kh * kw, cin // groups
        kg = k * groups
        need_input, need_offset, need_mask, need_weight, need_bias = ctx.needs_input_grad[:5]
        need_geometry = need_offset or need_mask
        grad_rows = grad_out.permute(0, 2, 3, 1).reshape(-1, cout)
        rows = grad_rows.shape[0]
        shifts = tl.new_tensor(_corner_shifts(w, groups))
        wmat_t = wmat.t()
        # gradient of the table seen as [rows, 4 corners · Cg] (one scatter per sample), folded afterwards
        grad_quad = table.new_zeros(table.shape[0], 4 * cg) if need_input else None
        grad_wmat = torch.zeros_like(wmat) if need_weight else None
        # per sample: d loss / d mask, d loss / d y, d loss / d x
        grad_geometry = table.new_empty(3, tl.shape[0]) if need_geometry else None
        chunks = list(_chunks(rows, kg * 4 * cg * table.element_size()))
        # single-row bags: embedding_bag then scales rows by per-sample weights in one fused gather, several
        # times faster than a broadcast multiply when rows are narrow (few channels per offset group)
        repeat4 = torch.arange(chunks[0][1] * kg if chunks else 0, device=tl.device).repeat_interleave(4)
        for s, e in chunks:
            n0, n1 = s * kg, e * kg
            go = grad_rows[s:e]
            idx = tl[n0:n1, None] + shifts
            f, mc = frac[:, n0:n1], None if m is None else m[n0:n1]
            w4 = corner_weights(f, mc)
            grad_cols = torch.mm(go, wmat_t).view(n1 - n0, cg)
            if need_weight:
                cols = F.embedding_bag(idx, table, mode="sum", per_sample_weights=w4)
                grad_wmat.addmm_(cols.view(e - s, k * cin).t(), go)
            if need_geometry:
                dots = torch.bmm(F.embedding(idx, table), grad_cols.unsqueeze(-1)).view(n1 - n0, 4)
                _geometry_grads(dots, f, mc, out=grad_geometry[:, n0:n1])
            if need_input:
                src = F.embedding_bag(
                    repeat4[: 4 * (n1 - n0), None], grad_cols, mode="sum", per_sample_weights=w4.view(-1, 1)
                ).view(n1 - n0, 4 * cg)
                grad_quad.index_add_(0, tl[n0:n1], src)

        grad_input = grad_offset = grad_mask = grad_weight = grad_bias = None
        if need_input:
            grad_table = grad_quad[:, :cg].clone()
            for j, shift in enumerate(_corner_shifts(w, groups)[1:], start=1):
                grad_table[shift:] += grad_quad[:-shift, j * cg : (j + 1) * cg]
            grad_input = grad_table.view(b, h + 2, w + 2, cin)[:, 1:-1, 1:-1].permute(0, 3, 1, 2).contiguous()
        if need_geometry:
            # (b, ho, wo, k, g) sample order -> the channel order of mask (g, k) and offset (g, k, dy/dx)
            per_sample = grad_geometry.view(3, b, ho, wo, k, groups).permute(0, 1, 5, 4, 2, 3)
            if need_mask:
                grad_mask = per_sample[0].reshape(b, groups * k, ho, wo)
            if need_offset:
                grad_offset = per_sample[1:].permute(1, 2, 3, 0, 4, 5).reshape(b, 2 * groups * k, ho, wo)
        if need_weight:
            blocks = grad_wmat.view(k, wgroups, cw, wgroups, cout // wgroups).diagonal(dim1=1, dim2=3)
            grad_weight = blocks.permute(3, 2, 1, 0).reshape(cout, cw, kh, kw)
        if need_bias:
            grad_bias = grad_rows.sum(0)
        return grad_input, grad_offset, grad_mask, grad_weight, grad_bias, None


def _forward_no_grad(
    input: Tensor, offset: Tensor, mask: Tensor | None, weight: Tensor, bias: Tensor | None, geo: _Geometry
) -> Tensor:
    """The forward pass without anything saved for a backward one: ``[B, Cout, Ho, Wo]``.

    The samples are planned block by block of output rows (bounded memory at test resolution), in fewer
    passes than :func:`_sample_plan`: the table has a two-pixel zero border, so that clamping the top-left
    corner into it sends every sample whose four corners are all outside the image to four zero rows
    (instead of zeroing its weights; the same sums). Offsets and mask are read in place through views in
    the sample order ``(b, ho, wo, k, g)``, without reordering copies, and the output is written in its
    layout by the transposed product (no transposing copy).
    """
    b, _, h, w = input.shape
    cout, _, kh, kw = weight.shape
    groups, (ho, wo) = geo.offset_groups, geo.out_size
    k = kh * kw
    wmat = _weight_matrix(weight, geo.weight_groups)
    out = input.new_empty(b, cout, ho, wo)
    kg = k * groups
    dev, dt = offset.device, offset.dtype
    table = padded_rows(input, groups, border=2)
    # [B, Ho, Wo, K, G, 2] and [B, Ho, Wo, K, G, 1]: views in the sample order, whatever the memory layout
    off = offset.permute(0, 2, 3, 1).unflatten(3, (groups, k, 2)).transpose(3, 4)
    m = None if mask is None else mask.permute(0, 2, 3, 1).unflatten(3, (groups, k, 1)).transpose(3, 4)
    tap_y = (torch.arange(kh, device=dev) * geo.dilation[0]).repeat_interleave(kw)
    tap_x = (torch.arange(kw, device=dev) * geo.dilation[1]).repeat(kh)
    base_y = (torch.arange(ho, device=dev) * geo.stride[0] - geo.padding[0]).view(ho, 1) + tap_y
    base_x = (torch.arange(wo, device=dev) * geo.stride[1] - geo.padding[1]).view(wo, 1) + tap_x
    base_y, base_x = base_y.to(dt).view(ho, 1, k, 1), base_x.to(dt).view(1, wo, k, 1)
    group_ids = torch.arange(groups, device=dev)
    shifts = _corner_shifts(w, groups, border=2)
    step = max(1, _PLAN_BYTES // (80 * kg * wo))
    for bi in range(b):
        for h0 in range(0, ho, step):
            rows = slice(h0, min(ho, h0 + step))
            # integer base + offset: one rounding, exactly as torchvision forms the position
            shape = (rows.stop - h0, wo, k, groups)  # contiguous results: the temporaries follow
            y = torch.add(off[bi, rows, ..., 0], base_y[rows], out=offset.new_empty(shape))
            x = torch.add(off[bi, rows, ..., 1], base_x, out=offset.new_empty(shape))
            y0, x0 = y.floor(), x.floor()
            frac = offset.new_empty(4, *shape)
            hy, ly, hx, lx = frac
            torch.sub(y, y0, out=ly)
            torch.sub(x, x0, out=lx)
            torch.neg(ly, out=hy).add_(1)
            torch.neg(lx, out=hx).add_(1)
            # the whole block's corner weights at once: per chunk, the calls cost more than the products
            w4 = corner_weights(frac.view(4, -1), None if m is None else m[bi, rows].reshape(-1))
            # rows/columns 0, 1 and H + 2, H + 3 (W + 2, W + 3) of the table are zero; clamp after the cast:
            # far-away (or non-finite) positions still index inside the table
            row = y0.long().add_(2).clamp_(0, h + 2)
            col = x0.long().add_(2).clamp_(0, w + 2)
            tl = torch.add(col, row, alpha=w + 4).add_(bi * (h + 4) * (w + 4))
            if groups > 1:
                tl = tl * groups + group_ids
            _contract(
                table,
                tl.view(-1),
                lambda n0, n1, w4=w4: w4[n0:n1],
                shifts,
                wmat,
                bias,
                kg,
                out[bi, :, rows].view(cout, -1),
                pixels_last=False,
            )
    return out


def corner_weights(frac: Tensor, m: Tensor | None) -> Tensor:
    """``[n, 4]`` bilinear weights of the corners (y0x0, y0x1, y1x0, y1x1), times the mask.

    Args:
        frac: ``[4, n]`` factors ``(1 - ly, ly, 1 - lx, lx)``; m: ``[n]`` mask or None.
    """
    hy, ly, hx, lx = frac
    if m is not None:
        hy, ly = hy * m, ly * m
    w4 = frac.new_empty(frac.shape[1], 4)
    # four contiguous products written into strided columns: several times faster than torch.stack or a
    # broadcast outer product here
    for j, (a, b) in enumerate(((hy, hx), (hy, lx), (ly, hx), (ly, lx))):
        torch.mul(a, b, out=w4[:, j])
    return w4


def _geometry_grads(dots: Tensor, frac: Tensor, m: Tensor | None, out: Tensor) -> None:
    """Mask and position gradients of ``n`` samples from their corner dots (corner value · column gradient).

    Args:
        dots: ``[n, 4]`` in corner order (y0x0, y0x1, y1x0, y1x1); frac: ``[4, n]``; m: ``[n]`` or None.
        out: ``[3, n]`` receives d/d mask (the unmasked sample · gradient), d/dy, d/dx.
    """
    hy, ly, hx, lx = frac
    d00, d01, d10, d11 = dots.unbind(1)
    top = torch.addcmul(d00 * hx, d01, lx)  # interpolated along x on rows y0 and y1
    bottom = torch.addcmul(d10 * hx, d11, lx)
    torch.addcmul(hy * top, ly, bottom, out=out[0])
    torch.sub(bottom, top, out=out[1])
    torch.addcmul((d01 - d00) * hy, d11 - d10, ly, out=out[2])
    if m is not None:
        out[1:] *= m
