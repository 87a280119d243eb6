"""Correlation cost volume with pixel-wise view weights (reference ``DepthNet`` / ``PixelwiseNet``)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gcmvs.geometry import homography_warp
from gcmvs.models.layers import conv3d_gn_relu

__all__ = ["PixelwiseNet", "aggregate_views", "correlation", "source_similarities", "upsample_view_weights"]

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


def source_similarities(ref_feat: Tensor, src_feats: Tensor, ref_proj: Tensor, src_projs: Tensor,
                        depth_hypos: Tensor) -> Tensor:
    """Warp every source view onto the hypothesis planes and correlate it with the reference.

    The S source views are folded into the batch so that one warp call serves all of them.

    Args:
        ref_feat: [B, C, h, w].
        src_feats: [B, S, C, h, w].
        ref_proj: [B, 4, 4] reference projection matrix at this stage's resolution.
        src_projs: [B, S, 4, 4].
        depth_hypos: [B, D, h, w].

    Returns:
        [B, S, D, h, w] per-view similarity.
    """
    b, s, c, h, w = src_feats.shape
    warped = homography_warp(src_feats.reshape(b * s, c, h, w), src_projs.reshape(b * s, 4, 4),
                             ref_proj.repeat_interleave(s, dim=0), depth_hypos.repeat_interleave(s, dim=0))
    return correlation(ref_feat, warped.view(b, s, c, *warped.shape[2:]))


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

    Three 1×1×1 plain Conv3d+GN+ReLU layers 1→8→16→8 (no weight standardisation), a 1×1×1 Conv3d 8→1
    with bias, a sigmoid, then the max over the D planes. 337 parameters.
    """

    def __init__(self):
        super().__init__()
        self.conv0 = conv3d_gn_relu(1, 8, kernel_size=1, weight_std=False)
        self.conv1 = conv3d_gn_relu(8, 16, kernel_size=1, weight_std=False)
        self.conv2 = conv3d_gn_relu(16, 8, kernel_size=1, weight_std=False)
        self.conv3 = nn.Conv3d(8, 1, kernel_size=1)

    def forward(self, similarity: Tensor) -> Tensor:
        """[N, D, h, w] similarity of N (batch × view) pairs -> [N, h, w] weight in (0, 1)."""
        x = self.conv3(self.conv2(self.conv1(self.conv0(similarity[:, None]))))
        return torch.sigmoid(x[:, 0]).amax(dim=1)

    def reference_keys(self) -> dict[str, str]:
        """Own state-dict key -> reference key relative to ``DepthNet.pixel_wise_net.`` (same layout)."""
        return {k: k for k in self.state_dict()}
