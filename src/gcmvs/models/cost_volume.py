"""Cost volumes: correlation with pixel-wise view weights (reference ``DepthNet`` / ``PixelwiseNet``; also
TransMVSNet's) and the variance volume of MVSNet / CasMVSNet."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gcmvs.geometry import homography_grid, homography_warp, warp_dtype
from gcmvs.models.layers import conv3d_bn_relu, conv3d_gn_relu
from gcmvs.ops.deform_conv import corner_weights, padded_rows

__all__ = [
    "PixelwiseNet",
    "aggregate_views",
    "correlation",
    "gathered_correlation",
    "source_similarities",
    "upsample_view_weights",
    "variance_volume",
]

AGG_EPS = 1e-5  # added to Σ w in the weighted view average, as in the reference
_GATHER_BYTES = 1 << 25  # temporaries per block of (plane, pixel) samples of the gathered correlation


def correlation(ref_feat: Tensor, warped: Tensor) -> Tensor:
    """Channel-averaged correlation of warped source features with the reference feature.

    Args:
        ref_feat: [B, C, h, w] reference-view feature.
        warped: [B, S, C, D, h, w] source features warped onto the D hypothesis planes.

    Returns:
        [B, S, D, h, w] similarity ``mean_c(warped · ref)``.
    """
    return (warped * ref_feat[:, None, :, None]).mean(dim=2)


def source_similarities(
    ref_feat: Tensor, src_feats: Tensor, ref_proj: Tensor, src_projs: Tensor, depth_hypos: Tensor
) -> Tensor:
    """Warp every source view onto the hypothesis planes and correlate it with the reference.

    One view at a time: only one warped volume ``[B, C, D, h, w]`` exists at once (C times the size of the
    result), which bounds the memory at test resolution; the views are independent, so the result is the
    same as warping them together.

    Args:
        ref_feat: [B, C, h, w].
        src_feats: [B, S, C, h, w].
        ref_proj: [B, 4, 4] reference projection matrix at this stage's resolution.
        src_projs: [B, S, 4, 4].
        depth_hypos: [B, D, h, w].

    Returns:
        [B, S, D, h, w] per-view similarity.
    """
    gather = ref_feat.device.type == "cpu" and not (
        torch.is_grad_enabled() and (ref_feat.requires_grad or src_feats.requires_grad)
    )
    sims = [
        gathered_correlation(ref_feat, src, proj, ref_proj, depth_hypos)[:, None]
        if gather
        else correlation(ref_feat, homography_warp(src, proj, ref_proj, depth_hypos)[:, None])
        for src, proj in zip(src_feats.unbind(1), src_projs.unbind(1), strict=True)
    ]
    return torch.cat(sims, dim=1)


def gathered_correlation(
    ref_feat: Tensor, src_feat: Tensor, src_proj: Tensor, ref_proj: Tensor, depth_hypos: Tensor
) -> Tensor:
    """``correlation(ref_feat, homography_warp(...))`` of one source view without gradient, as the CPU
    computes it fastest: each bilinear sample gathers its four corners as channels-last rows of a
    zero-bordered table (``embedding_bag``; ``grid_sample`` reads every channel plane apart, 2-4x slower at
    the test resolution), block by block of planes and pixels (bounded memory), and the warped volume never
    exists. The same grid (:func:`~gcmvs.geometry.homography_grid`) and ``grid_sample``'s
    unnormalisation and corner weights: the result differs by the rounding of the sums' order (a few ulp).

    Args:
        ref_feat: [B, C, h, w]; src_feat: [B, C, h, w]; src_proj, ref_proj: [B, 4, 4];
        depth_hypos: [B, D, h, w].

    Returns:
        [B, D, h, w] similarity, float32 at least.
    """
    b, c, h, w = src_feat.shape
    d, p = depth_hypos.shape[1], h * w
    if ref_feat.shape != src_feat.shape or depth_hypos.shape != (b, d, h, w):
        raise ValueError(
            f"gathered_correlation: ref_feat {list(ref_feat.shape)}, src_feat {list(src_feat.shape)} and "
            f"depth_hypos {list(depth_hypos.shape)} disagree on B, h or w"
        )
    dtype = warp_dtype(src_proj, src_feat)
    with torch.autocast(src_feat.device.type, enabled=False):
        src_proj, ref_proj, depth = (
            src_proj.to(dtype),
            ref_proj.to(dtype),
            depth_hypos.to(dtype).view(b, d, p),
        )
        table = padded_rows(src_feat.to(dtype), 1, border=2)  # [B·(h+4)·(w+4), C]
        ref_rows = ref_feat.to(dtype).permute(0, 2, 3, 1).reshape(b, p, c)
        out = ref_rows.new_empty(b, d, p)
        wp = w + 4
        shifts = torch.tensor([0, 1, wp, wp + 1], device=table.device)
        step = max(1, _GATHER_BYTES // (c * table.element_size() + 112))  # samples per block
        planes = max(1, step // p)
        for bi in range(b):
            for d0 in range(0, d, planes):
                for p0 in range(0, p, step):
                    dd, pp = slice(d0, min(d, d0 + planes)), slice(p0, min(p, p0 + step))
                    grid = homography_grid(
                        src_proj[bi : bi + 1], ref_proj[bi : bi + 1], depth[bi : bi + 1, dd, pp], h, w, pp
                    )[0]  # [planes, n, 2]
                    # grid_sample's unnormalisation (align_corners=True) and its corner order
                    x = grid[..., 0].add(1).mul_((w - 1) / 2)
                    y = grid[..., 1].add(1).mul_((h - 1) / 2)
                    x0, y0 = x.floor(), y.floor()
                    frac = x.new_empty(4, *x.shape)
                    torch.sub(y, y0, out=frac[1])
                    torch.sub(x, x0, out=frac[3])
                    torch.neg(frac[1], out=frac[0]).add_(1)
                    torch.neg(frac[3], out=frac[2]).add_(1)
                    # rows/columns 0, 1 and h+2, h+3 (w+2, w+3) of the table are zero: a top-left corner
                    # clamped into that border (after the cast: far or non-finite positions too) samples zeros
                    row = y0.long().add_(2).clamp_(0, h + 2)
                    col = x0.long().add_(2).clamp_(0, w + 2)
                    top_left = torch.add(col, row, alpha=wp).add_(bi * (h + 4) * wp).view(-1, 1)
                    samples = F.embedding_bag(
                        top_left + shifts,
                        table,
                        mode="sum",
                        per_sample_weights=corner_weights(frac.view(4, -1), None),
                    )
                    samples = samples.view(*x.shape, c).mul_(ref_rows[bi, pp])
                    torch.sum(samples, -1, out=out[bi, dd, pp]).div_(c)
    return out.view(b, d, h, w)


def variance_volume(
    ref_feat: Tensor, src_feats: Tensor, ref_proj: Tensor, src_projs: Tensor, depth_hypos: Tensor
) -> Tensor:
    """Variance cost volume (MVSNet, CasMVSNet): per channel, the variance of the N = S + 1 views' features.

    Source features are warped onto the hypothesis planes (zeros outside the source image, as CasMVSNet);
    ``Var = Σ_views (f − mean)² / N``, equal to CasMVSNet's ``E[f²] − E[f]²`` in exact arithmetic but free of
    its cancellation. Computed in at least fp32 (also under autocast). All S views are warped in one call.

    Args:
        ref_feat: [B, C, h, w] reference feature.
        src_feats: [B, S, C, h, w].
        ref_proj: [B, 4, 4] reference projection matrix at this stage's resolution.
        src_projs: [B, S, 4, 4].
        depth_hypos: [B, D, h, w].

    Returns:
        [B, C, D, h, w].
    """
    b, s, c, h, w = src_feats.shape
    warped = homography_warp(
        src_feats.reshape(b * s, c, h, w),
        src_projs.reshape(b * s, 4, 4),
        ref_proj.repeat_interleave(s, dim=0),
        depth_hypos.repeat_interleave(s, dim=0),
    )
    dtype = torch.promote_types(warped.dtype, torch.float32)
    warped = warped.view(b, s, c, *warped.shape[2:]).to(dtype)
    ref = ref_feat.to(dtype)[:, :, None]  # [B, C, 1, h, w], the same at every plane
    mean = (warped.sum(dim=1) + ref) / (s + 1)
    return ((warped - mean[:, None]).square().sum(dim=1) + (ref - mean).square()) / (s + 1)


def aggregate_views(similarities: Tensor, view_weights: Tensor) -> Tensor:
    """Weighted mean over source views, ``Σ_i w_i·sim_i / (Σ_i w_i + 1e-5)``.

    Args:
        similarities: [B, S, D, h, w].
        view_weights: [B, S, h, w] non-negative per-pixel view weights.

    Returns:
        [B, D, h, w] aggregated similarity.
    """
    num = (similarities * view_weights[:, :, None]).sum(dim=1)
    return num / (view_weights.sum(dim=1)[:, None] + AGG_EPS)


def upsample_view_weights(view_weights: Tensor, size: tuple[int, int]) -> Tensor:
    """Nearest resize of [B, S, h, w] view weights to ``size`` (the reference's nearest ×2 per stage)."""
    return F.interpolate(view_weights, size=size, mode="nearest")


class PixelwiseNet(nn.Module):
    """Per-pixel visibility weight of a source view from its similarity volume (stage 1 only).

    1×1×1 plain Conv3d+norm+ReLU layers 1 → ``hidden_channels`` (no weight standardisation), a 1×1×1 Conv3d to
    1 channel with bias, a sigmoid, then the max over the D planes. The defaults are the reference's
    1→8→16→8 with GroupNorm (337 parameters); TransMVSNet's is ``hidden_channels=(16, 8), norm="bn"`` (201).
    Children ``conv0`` … ``conv{len(hidden_channels)}`` in order.

    Args:
        hidden_channels: widths of the hidden layers.
        norm: ``"gn"`` (GroupNorm, 4 groups) or ``"bn"`` (BatchNorm3d).
    """

    def __init__(self, hidden_channels: Sequence[int] = (8, 16, 8), norm: str = "gn"):
        super().__init__()
        if norm not in ("gn", "bn") or not hidden_channels:
            raise ValueError(
                f"PixelwiseNet: need norm 'gn' or 'bn' and at least one hidden layer, got "
                f"norm={norm!r}, hidden_channels={list(hidden_channels)}"
            )
        widths = (1, *(int(c) for c in hidden_channels))
        for i, (cin, cout) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
            block = (
                conv3d_gn_relu(cin, cout, kernel_size=1, weight_std=False)
                if norm == "gn"
                else conv3d_bn_relu(cin, cout, kernel_size=1)
            )
            self.add_module(f"conv{i}", block)
        self.add_module(f"conv{len(widths) - 1}", nn.Conv3d(widths[-1], 1, kernel_size=1))

    def forward(self, similarity: Tensor) -> Tensor:
        """[N, D, h, w] similarity of N (batch × view) pairs -> [N, h, w] weight in (0, 1).

        In eval mode without gradient one pair at a time, its 1×1×1 convolutions as matrix products on the
        ``[C, D·h·w]`` volume: the hidden volumes are 16 times the input (at the DTU test setting the peak
        memory of the whole network), every layer is per pair there (GroupNorm, eval BatchNorm), and the
        CPU's Conv3d takes several times longer over these few channels than the product (the same sums of
        at most 16 terms, in another order: a few ulp).
        """
        if not self.training and not torch.is_grad_enabled():
            return torch.cat([self._pointwise(pair) for pair in similarity.split(1)])
        x = similarity[:, None]
        for layer in self.children():
            x = layer(x)
        return torch.sigmoid(x[:, 0]).amax(dim=1)

    def _pointwise(self, pair: Tensor) -> Tensor:
        """:meth:`forward` of one pair ``[1, D, h, w]`` without gradient."""
        *blocks, last = self.children()
        shape = pair.shape[1:]
        x = pair.reshape(1, -1)  # [C = 1, D·h·w]
        for block in blocks:
            x = block.conv.weight.flatten(1) @ x
            norm = block.gn if hasattr(block, "gn") else block.bn
            x = F.relu(norm(x.view(1, -1, *shape)), inplace=True).view(x.shape)
        x = torch.addmm(last.bias[:, None], last.weight.flatten(1), x)
        return torch.sigmoid(x.view(1, *shape)).amax(dim=1)

    def reference_keys(self) -> dict[str, str]:
        """Own state-dict key -> reference key relative to ``DepthNet.pixel_wise_net.`` (same layout)."""
        return {k: k for k in self.state_dict()}
