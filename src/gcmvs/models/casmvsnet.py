"""CasMVSNet (Gu et al., CVPR 2020) as a preset of the gcmvs cascade, for GC as a plug-in (paper Table 6)."""

from __future__ import annotations

from collections.abc import Sequence

from gcmvs.models.cascade import CascadeMVSNet

__all__ = ["CasMVSNet"]


class CasMVSNet(CascadeMVSNet):
    """CasMVSNet: plain FPN, variance cost volume, one 3-D U-Net per stage, soft-argmin depth regression.

    With the defaults: BatchNorm everywhere, 48/32/8 planes, depth interval ratios 4/2/1 (its paper's
    defaults), 934,304 parameters (feature net 48,920; U-Nets on 32/16/8-channel variance volumes 298,008 +
    294,552 + 292,824). ``outputs[stage]["depth"]`` is differentiable (train with ``loss=smooth_l1``);
    ``confidence`` is CasMVSNet's probability mass of the 4 planes around the regressed one.

    Args:
        feature: ``"plain"`` (CasMVSNet), ``"arf"`` (TransMVSNet's deformable heads) or ``"deformable"``
            (GC-MVSNet's FPN).
        norm: ``"bn"`` (CasMVSNet) or ``"gn_ws"`` (GroupNorm + weight standardisation, GC-MVSNet).
        ndepths, depth_interval_ratios, per_sample_range, cr_base_channels, clamp_hypotheses: see
            :class:`CascadeMVSNet`.
    """

    def __init__(
        self,
        feature: str = "plain",
        norm: str = "bn",
        ndepths: Sequence[int] = (48, 32, 8),
        depth_interval_ratios: Sequence[float] = (4.0, 2.0, 1.0),
        per_sample_range: bool = False,
        cr_base_channels: int = 8,
        clamp_hypotheses: bool = False,
    ):
        super().__init__(
            feature=feature,
            norm=norm,
            fmt=False,
            cost_volume="variance",
            view_weight_channels=None,
            head="regression",
            ndepths=ndepths,
            depth_interval_ratios=depth_interval_ratios,
            per_sample_range=per_sample_range,
            cr_base_channels=cr_base_channels,
            clamp_hypotheses=clamp_hypotheses,
        )
