"""GC-MVSNet: deformable FPN + FMT features, three-stage cascade of correlation cost volumes and 3-D U-Nets.

The geometric-consistency penalty of the paper only enters the loss; the network is the reference's cascade,
the GC-MVSNet preset of :class:`~gcmvs.models.cascade.CascadeMVSNet`.
"""

from __future__ import annotations

from collections.abc import Sequence

from gcmvs.models.cascade import CascadeMVSNet, winner_take_all

__all__ = ["GCMVSNet", "winner_take_all"]


class GCMVSNet(CascadeMVSNet):
    """The GC-MVSNet cascade (1,235,979 parameters with the defaults, in the reference's state-dict layout).

    Deformable FPN with GroupNorm + weight standardisation, FMT, channel-averaged correlation fused with
    pixel-wise view weights (PixelwiseNet 1→8→16→8→1), one 3-D U-Net per stage, winner-takes-all depth.

    Args:
        ndepths: planes per stage, each a multiple of 8 (the U-Net halves D three times).
        depth_interval_ratios: r_s; stage-s planes span ±(n_s/2)·r_s·interval around the previous depth.
            r_1 has no effect: stage 1 always spans the whole file range (as in the reference).
        per_sample_range: ``False`` (reference) takes the interval of batch element 0 for the whole batch;
            ``True`` uses each sample's own (differs only when a batch mixes depth ranges).
        cr_base_channels: base channels of the three 3-D U-Nets.
        ws_per_output: weight standardisation of the U-Nets' transposed convs per output filter instead of the
            reference's per input channel (not compatible with the reference checkpoint).
        clamp_hypotheses: shift stage-2/3 windows inside the file's depth range (the reference does not).
        feature, norm: the paper's "other modifications" as switches (see :class:`CascadeMVSNet`):
            ``feature="arf"`` / ``"plain"`` drop the deformable bottom-up convs, ``norm="bn"`` uses BatchNorm;
            anything but the defaults is incompatible with the reference checkpoint.
    """

    def __init__(
        self,
        ndepths: Sequence[int] = (48, 32, 8),
        depth_interval_ratios: Sequence[float] = (2.0, 0.8, 0.4),
        per_sample_range: bool = False,
        cr_base_channels: int = 8,
        ws_per_output: bool = False,
        feature: str = "deformable",
        norm: str = "gn_ws",
        clamp_hypotheses: bool = False,
    ):
        super().__init__(
            feature=feature,
            norm=norm,
            fmt=True,
            cost_volume="correlation",
            view_weight_channels=(8, 16, 8),
            head="wta",
            ndepths=ndepths,
            depth_interval_ratios=depth_interval_ratios,
            per_sample_range=per_sample_range,
            cr_base_channels=cr_base_channels,
            ws_per_output=ws_per_output,
            clamp_hypotheses=clamp_hypotheses,
        )
