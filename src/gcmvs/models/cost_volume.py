"""Cost volumes: correlation with pixel-wise view weights (reference ``DepthNet`` / ``PixelwiseNet``; also
TransMVSNet's) and the variance volume of MVSNet / CasMVSNet."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gcmvs.geometry import homography_warp
from gcmvs.models.layers import conv3d_bn_relu, conv3d_gn_relu

__all__ = [
    "PixelwiseNet",
    "aggregate_views",
    "correlation",
    "source_similarities",
    "upsample_view_weights",
    "variance_volume",
]

AGG_EPS = 1e-5  # added to Σ w in the weighted view average, as in the reference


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
    sims = [
        correlation(ref_feat, homography_warp(src, proj, ref_proj, depth_hypos)[:, None])
        for src, proj in zip(src_feats.unbind(1), src_projs.unbind(1), strict=True)
    ]
    return torch.cat(sims, dim=1)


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
        """[N, D, h, w] similarity of N (batch × view) pairs -> [N, h, w] weight in (0, 1)."""
        x = similarity[:, None]
        for layer in self.children():
            x = layer(x)
        return torch.sigmoid(x[:, 0]).amax(dim=1)

    def reference_keys(self) -> dict[str, str]:
        """Own state-dict key -> reference key relative to ``DepthNet.pixel_wise_net.`` (same layout)."""
        return {k: k for k in self.state_dict()}
