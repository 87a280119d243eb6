"""TransMVSNet (Ding et al., CVPR 2022) as a preset of the gcmvs cascade, for GC as a plug-in (paper Table 6).

TransMVSNet trains with the focal loss (``loss=focal``); TransMVSNet-B, the GC-MVSNet paper's baseline, is the
same network trained with the cross-entropy (``loss=ce``).
"""

from __future__ import annotations

from collections.abc import Sequence

from gcmvs.models.cascade import CascadeMVSNet

__all__ = ["TransMVSNet"]


class TransMVSNet(CascadeMVSNet):
    """TransMVSNet: plain FPN with adaptive receptive field (deformable) heads, FMT, correlation cost volume
    with pixel-wise view weights (PixelwiseNet 1→16→8→1), one 3-D U-Net per stage, winner-takes-all depth.

    With the defaults: BatchNorm everywhere, 48/32/8 planes, depth interval ratios 4/1/0.5 (its training
    script), 1,148,924 parameters (feature net 202,915; FMT 68,352 + pathway 3,520; U-Nets 3 × 291,312;
    PixelwiseNet 201). ``confidence`` is the maximum probability.

    Args:
        feature: ``"arf"`` (TransMVSNet), ``"plain"`` (no deformable conv) or ``"deformable"`` (GC-MVSNet's
            FPN).
        norm: ``"bn"`` (TransMVSNet) or ``"gn_ws"`` (GroupNorm + weight standardisation, GC-MVSNet).
        ndepths, depth_interval_ratios, per_sample_range, cr_base_channels, clamp_hypotheses: see
            :class:`CascadeMVSNet`.
    """

    def __init__(
        self,
        feature: str = "arf",
        norm: str = "bn",
        ndepths: Sequence[int] = (48, 32, 8),
        depth_interval_ratios: Sequence[float] = (4.0, 1.0, 0.5),
        per_sample_range: bool = False,
        cr_base_channels: int = 8,
        clamp_hypotheses: bool = False,
    ):
        super().__init__(
            feature=feature,
            norm=norm,
            fmt=True,
            cost_volume="correlation",
            view_weight_channels=(16, 8),
            head="wta",
            ndepths=ndepths,
            depth_interval_ratios=depth_interval_ratios,
            per_sample_range=per_sample_range,
            cr_base_channels=cr_base_channels,
            clamp_hypotheses=clamp_hypotheses,
        )
