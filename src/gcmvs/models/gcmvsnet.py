"""GC-MVSNet: deformable FPN + FMT features, three-stage cascade of correlation cost volumes and 3-D U-Nets.

The geometric-consistency penalty of the paper only enters the loss; the network is the reference's cascade.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from gcmvs.geometry import projection_matrix, scale_intrinsics
from gcmvs.models.cost_volume import PixelwiseNet, aggregate_views, source_similarities, upsample_view_weights
from gcmvs.models.feature import DeformableFPN
from gcmvs.models.fmt import FMTWithPathway
from gcmvs.models.hypotheses import base_interval, local_hypotheses, uniform_hypotheses
from gcmvs.models.regularization import CostRegNet

__all__ = ["GCMVSNet", "STAGES", "winner_take_all"]

STAGES = ("stage1", "stage2", "stage3")
STAGE_SCALES = (4, 2, 1)  # input size / stage size


def winner_take_all(prob_volume: Tensor, depth_hypos: Tensor) -> tuple[Tensor, Tensor]:
    """WTA depth and its probability.

    Args:
        prob_volume: [B, D, h, w] probabilities over the planes.
        depth_hypos: [B, D, h, w].

    Returns:
        depth [B, h, w] = the hypothesis of the most probable plane (first one on ties);
        confidence [B, h, w] = that maximum probability, detached.
    """
    conf, idx = prob_volume.max(dim=1, keepdim=True)
    return torch.gather(depth_hypos, 1, idx)[:, 0], conf[:, 0].detach()


class GCMVSNet(nn.Module):
    """The GC-MVSNet cascade.

    Args:
        ndepths: planes per stage, each a multiple of 8 (the U-Net halves D three times).
        depth_interval_ratios: r_s; stage-s planes span ±(n_s/2)·r_s·interval around the previous depth.
            r_1 has no effect: stage 1 always spans the whole file range (as in the reference).
        per_sample_range: ``False`` (reference) takes the interval of batch element 0 for the whole batch;
            ``True`` uses each sample's own (differs only when a batch mixes depth ranges).
        cr_base_channels: base channels of the three 3-D U-Nets.
        ws_per_output: weight standardisation of the U-Nets' transposed convs per output filter instead of the
            reference's per input channel (not compatible with the reference checkpoint).
    """

    def __init__(self, ndepths: Sequence[int] = (48, 32, 8),
                 depth_interval_ratios: Sequence[float] = (2.0, 0.8, 0.4), per_sample_range: bool = False,
                 cr_base_channels: int = 8, ws_per_output: bool = False):
        super().__init__()
        ndepths = tuple(int(n) for n in ndepths)
        depth_interval_ratios = tuple(float(r) for r in depth_interval_ratios)
        if len(ndepths) != len(STAGES) or len(depth_interval_ratios) != len(STAGES):
            raise ValueError(f"ndepths and depth_interval_ratios need {len(STAGES)} values each, "
                             f"got {ndepths} and {depth_interval_ratios}")
        if any(n < 8 or n % 8 for n in ndepths):
            raise ValueError(f"ndepths must be positive multiples of 8 (3-D U-Net), got {ndepths}")
        if any(r <= 0 for r in depth_interval_ratios[1:]):
            raise ValueError(f"depth_interval_ratios of stages 2-3 must be > 0, got {depth_interval_ratios}")
        self.ndepths = ndepths
        self.depth_interval_ratios = depth_interval_ratios
        self.per_sample_range = per_sample_range
        self.hparams = {"ndepths": list(ndepths), "depth_interval_ratios": list(depth_interval_ratios),
                        "per_sample_range": per_sample_range, "cr_base_channels": cr_base_channels,
                        "ws_per_output": ws_per_output}

        # registered in the reference's state-dict order
        self.feature = DeformableFPN()
        self.fmt = FMTWithPathway()
        self.cost_regularization = nn.ModuleList(
            CostRegNet(1, cr_base_channels, ws_per_output=ws_per_output) for _ in STAGES)
        self.view_weight_net = PixelwiseNet()

    def forward(self, batch: dict[str, Tensor]) -> dict[str, dict[str, Tensor]]:
        """Depth of the reference view (view 0) at the three stages.

        Args:
            batch: the training batch of the conventions; uses ``imgs`` [B, N, 3, H, W] (all N views are
                fed to the network), ``intrinsics`` [B, V≥N, 3, 3] at full resolution, ``extrinsics``
                [B, V≥N, 4, 4] and ``depth_values`` [B, Ndepth].

        Returns:
            ``{stage: {"depth" [B, h, w], "confidence" [B, h, w], "prob_volume" [B, D, h, w],
            "depth_values" [B, D, h, w]}}`` for stage1 (H/4), stage2 (H/2), stage3 (H).
        """
        for key in ("imgs", "intrinsics", "extrinsics", "depth_values"):
            if key not in batch:
                raise KeyError(f"GCMVSNet.forward: the batch has no {key!r} entry")
        imgs = batch["imgs"]
        n = imgs.shape[1]
        intrinsics, extrinsics = batch["intrinsics"][:, :n], batch["extrinsics"][:, :n]
        if intrinsics.shape[1] < n or extrinsics.shape[1] < n:
            raise ValueError(f"GCMVSNet.forward: {n} images but only {intrinsics.shape[1]} intrinsics / "
                             f"{extrinsics.shape[1]} extrinsics")
        projs = [projection_matrix(scale_intrinsics(intrinsics, 1.0 / s), extrinsics) for s in STAGE_SCALES]
        return self.cascade(imgs, projs, batch["depth_values"])

    def cascade(self, imgs: Tensor, projs: Sequence[Tensor],
                depth_values: Tensor) -> dict[str, dict[str, Tensor]]:
        """The network proper, given per-stage projection matrices.

        Args:
            imgs: [B, N, 3, H, W], view 0 = reference, H and W divisible by 32, N ≥ 2.
            projs: per stage, [B, N, 4, 4] projection matrices ``[[K_s·E[:3]], [0 0 0 1]]`` with K_s at
                that stage's resolution.
            depth_values: [B, Ndepth] file hypotheses; only the first and last values are used.

        Returns:
            as :meth:`forward`.
        """
        _check_inputs(imgs, projs, depth_values)
        return self.depth_cascade(self.features(imgs), projs, depth_values)

    def features(self, imgs: Tensor) -> list[dict[str, Tensor]]:
        """Feature pyramid on all B·N views in one batch, then the FMT.

        Args:
            imgs: [B, N, 3, H, W].

        Returns:
            N dicts (view 0 = reference) ``{"stage1": [B, 32, H/4, W/4], "stage2": [B, 16, H/2, W/2],
            "stage3": [B, 8, H, W]}``.
        """
        b, n = imgs.shape[:2]
        feats = self.feature(imgs.flatten(0, 1))
        return self.fmt([{k: v.unflatten(0, (b, n))[:, i] for k, v in feats.items()} for i in range(n)])

    def depth_cascade(self, views: Sequence[dict[str, Tensor]], projs: Sequence[Tensor],
                      depth_values: Tensor) -> dict[str, dict[str, Tensor]]:
        """The three cost-volume stages on given features.

        Args:
            views: N feature dicts as returned by :meth:`features`.
            projs, depth_values: as :meth:`cascade`.

        Returns:
            as :meth:`forward`.
        """
        b, n = projs[0].shape[:2]
        height, width = views[0][STAGES[-1]].shape[-2:]  # stage 3 is at input resolution
        interval = base_interval(depth_values, per_sample=self.per_sample_range)
        outputs: dict[str, dict[str, Tensor]] = {}
        depth = view_weights = None
        for s, (stage, scale) in enumerate(zip(STAGES, STAGE_SCALES, strict=True)):
            h, w = height // scale, width // scale
            ndepth = self.ndepths[s]
            if s == 0:
                hypos = uniform_hypotheses(depth_values, ndepth, h, w)
            else:
                half_range = ndepth / 2 * (self.depth_interval_ratios[s] * interval)
                hypos = local_hypotheses(depth, ndepth, half_range, (height, width), (h, w))

            ref_feat = views[0][stage]
            src_feats = torch.stack([v[stage] for v in views[1:]], dim=1)
            proj = projs[s]
            sims = source_similarities(ref_feat, src_feats, proj[:, 0], proj[:, 1:], hypos)
            if s == 0:
                weights = self.view_weight_net(sims.flatten(0, 1)).view(b, n - 1, h, w)
                view_weights = weights.detach()  # later stages reuse them without gradient
            else:
                view_weights = upsample_view_weights(view_weights, (h, w))
                weights = view_weights
            cost = self.cost_regularization[s](aggregate_views(sims, weights)[:, None])[:, 0]

            # at least fp32: under autocast the U-Net may return half precision
            prob_volume = torch.log_softmax(cost.to(torch.promote_types(cost.dtype, torch.float32)), 1).exp()
            depth, confidence = winner_take_all(prob_volume, hypos)
            outputs[stage] = {"depth": depth, "confidence": confidence, "prob_volume": prob_volume,
                              "depth_values": hypos}
        return outputs


def _check_inputs(imgs: Tensor, projs: Sequence[Tensor], depth_values: Tensor) -> None:
    if imgs.dim() != 5 or imgs.shape[2] != 3:
        raise ValueError(f"GCMVSNet: imgs must be [B, N, 3, H, W], got {tuple(imgs.shape)}")
    b, n, _, height, width = imgs.shape
    if n < 2:
        raise ValueError(f"GCMVSNet: needs a reference and at least one source view, got N = {n}")
    if height % 32 or width % 32:
        raise ValueError(f"GCMVSNet: image height and width must be divisible by 32, got {height}x{width}")
    if len(projs) != len(STAGES) or any(tuple(p.shape) != (b, n, 4, 4) for p in projs):
        raise ValueError(f"GCMVSNet: need {len(STAGES)} projection tensors of shape {(b, n, 4, 4)}, "
                         f"got {[tuple(p.shape) for p in projs]}")
    if depth_values.dim() != 2 or depth_values.shape[0] != b or depth_values.shape[1] < 2:
        raise ValueError(f"GCMVSNet: depth_values must be [B={b}, Ndepth>=2], "
                         f"got {tuple(depth_values.shape)}")
    if not torch.isfinite(depth_values).all():
        raise ValueError("GCMVSNet: depth_values contains non-finite values")
