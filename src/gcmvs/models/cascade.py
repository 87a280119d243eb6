"""One coarse-to-fine cascade for GC-MVSNet and the baselines of the paper's Table 6 (CasMVSNet, TransMVSNet).

The three networks share the cascade (three stages at 1/4, 1/2 and full resolution, depth hypotheses from
:mod:`gcmvs.models.hypotheses`, one 3-D U-Net per stage) and differ in components chosen by name:

==============  =====================  ==================================  ==========================
component       GC-MVSNet              TransMVSNet                         CasMVSNet
==============  =====================  ==================================  ==========================
``feature``     ``deformable``         ``arf`` (plain + deformable heads)  ``plain``
``norm``        ``gn_ws``              ``bn``                              ``bn``
``fmt``         yes                    yes                                 no
``cost_volume`` ``correlation``        ``correlation``                     ``variance``
view weights    PixelwiseNet 8-16-8    PixelwiseNet 16-8                   none
``head``        ``wta``                ``wta``                             ``regression``
==============  =====================  ==================================  ==========================

``norm`` is GC-MVSNet's "GroupNorm + weight standardisation" (``gn_ws``) or BatchNorm (``bn``) in the feature
network, the view-weight network and the 3-D U-Nets.
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from gcmvs.geometry import STAGE_SCALES, STAGES, projection_matrix, scale_intrinsics
from gcmvs.models.cost_volume import (
    PixelwiseNet,
    aggregate_views,
    source_similarities,
    upsample_view_weights,
    variance_volume,
)
from gcmvs.models.feature import DeformableFPN, PlainFPN
from gcmvs.models.fmt import FMTWithPathway
from gcmvs.models.hypotheses import base_interval, local_hypotheses, uniform_hypotheses
from gcmvs.models.regularization import CostRegNet

__all__ = [
    "COST_VOLUMES",
    "FEATURES",
    "HEADS",
    "NORMS",
    "CascadeMVSNet",
    "regression_confidence",
    "soft_argmin",
    "winner_take_all",
]

FEATURE_CHANNELS = (32, 16, 8)  # per stage, for base_channels = 8

FEATURES = ("deformable", "arf", "plain")
NORMS = ("gn_ws", "bn")
COST_VOLUMES = ("correlation", "variance")
HEADS = ("wta", "regression")


def winner_take_all(prob_volume: Tensor, depth_hypos: Tensor) -> tuple[Tensor, Tensor]:
    """WTA depth and its probability (GC-MVSNet, TransMVSNet).

    Args:
        prob_volume: [B, D, h, w] probabilities over the planes.
        depth_hypos: [B, D, h, w].

    Returns:
        depth [B, h, w] = the hypothesis of the most probable plane (first one on ties);
        confidence [B, h, w] = that maximum probability, detached.
    """
    conf, idx = prob_volume.max(dim=1, keepdim=True)
    return torch.gather(depth_hypos, 1, idx)[:, 0], conf[:, 0].detach()


def soft_argmin(prob_volume: Tensor, depth_hypos: Tensor) -> Tensor:
    """Differentiable depth regression (CasMVSNet): the expectation ``Σ_d p_d · depth_d``.

    Args:
        prob_volume: [B, D, h, w] probabilities over the planes.
        depth_hypos: [B, D, h, w].

    Returns:
        [B, h, w], with gradient through ``prob_volume``.
    """
    return (prob_volume * depth_hypos).sum(dim=1)


def regression_confidence(prob_volume: Tensor) -> Tensor:
    """CasMVSNet's photometric confidence: the probability mass of 4 planes around the regressed plane.

    The regressed plane is ``floor(Σ_d p_d · d)`` (soft-argmin over plane numbers, clamped to [0, D−1]); the
    confidence sums the probabilities of planes ``idx − 1 … idx + 2`` that exist.

    Args:
        prob_volume: [B, D, h, w].

    Returns:
        [B, h, w] in [0, 1], detached.
    """
    with torch.no_grad():
        d = prob_volume.shape[1]
        planes = torch.arange(d, device=prob_volume.device, dtype=prob_volume.dtype).view(1, d, 1, 1)
        idx = (prob_volume * planes).sum(dim=1, keepdim=True).floor().long().clamp_(0, d - 1)
        window = idx + torch.arange(-1, 3, device=idx.device).view(1, 4, 1, 1)  # [B, 4, h, w]
        inside = (window >= 0) & (window < d)
        return (prob_volume.gather(1, window.clamp(0, d - 1)) * inside).sum(dim=1)


def _choice(name: str, value: str, options: Sequence[str], owner: str) -> str:
    if value not in options:
        raise ValueError(f"{owner}: {name} must be one of {', '.join(map(repr, options))}, got {value!r}")
    return value


def build_feature_net(feature: str, norm: str) -> nn.Module:
    """The feature pyramid of a pipeline: ``deformable`` (GC-MVSNet), ``arf`` (TransMVSNet), ``plain``
    (CasMVSNet), each with GroupNorm + weight standardisation (``gn_ws``) or BatchNorm (``bn``)."""
    if feature == "deformable":
        return DeformableFPN(norm=norm)
    return PlainFPN(norm=norm, arf=feature == "arf")


class CascadeMVSNet(nn.Module):
    """Three-stage cascade MVS network with configurable components (module docstring table).

    Args:
        feature: ``"deformable"`` (every conv deformable), ``"arf"`` (plain bottom-up convs, deformable output
            heads) or ``"plain"`` (no deformable conv).
        norm: ``"gn_ws"`` (GroupNorm with 4 groups + weight standardisation where GC-MVSNet has it) or
            ``"bn"`` (BatchNorm, no weight standardisation), in the feature net, view-weight net and U-Nets.
        fmt: the FMT transformer at stage 1 with its pathway to stages 2–3.
        cost_volume: ``"correlation"`` (channel-averaged correlation per source view, fused with pixel-wise
            view weights; 1 channel) or ``"variance"`` (per-channel variance over all views; C channels).
        view_weight_channels: hidden widths of the view-weight PixelwiseNet of the correlation volume
            (GC-MVSNet (8, 16, 8), TransMVSNet (16, 8)); must be None for the variance volume.
        head: ``"wta"`` (winner-takes-all depth, confidence = max probability; for classification losses) or
            ``"regression"`` (soft-argmin depth with gradient, CasMVSNet's 4-plane confidence; for smooth-L1).
        ndepths: planes per stage, each a multiple of 8 (the U-Net halves D three times).
        depth_interval_ratios: r_s; stage-s planes span ±(n_s/2)·r_s·interval around the previous depth.
            r_1 has no effect: stage 1 always spans the whole file range (as in all three originals).
        per_sample_range: ``False`` takes the interval of batch element 0 for the whole batch (as the
            originals); ``True`` uses each sample's own.
        clamp_hypotheses: ``False`` (the originals) lets stage-2/3 planes leave the file's depth range;
            ``True`` shifts each pixel's window inside [first, last] file hypothesis of its sample.
        cr_base_channels: base channels of the three 3-D U-Nets.
        ws_per_output: with ``norm="gn_ws"``, standardise the U-Nets' transposed convs per output filter
            instead of GC-MVSNet's per input channel.

    ``forward(batch)`` takes the training batch of the conventions and returns, per stage,
    ``{"depth" [B, h, w], "confidence" [B, h, w], "prob_volume" [B, D, h, w], "depth_values" [B, D, h, w]}``.
    """

    def __init__(
        self,
        feature: str = "deformable",
        norm: str = "gn_ws",
        fmt: bool = True,
        cost_volume: str = "correlation",
        view_weight_channels: Sequence[int] | None = (8, 16, 8),
        head: str = "wta",
        ndepths: Sequence[int] = (48, 32, 8),
        depth_interval_ratios: Sequence[float] = (2.0, 0.8, 0.4),
        per_sample_range: bool = False,
        cr_base_channels: int = 8,
        ws_per_output: bool = False,
        clamp_hypotheses: bool = False,
    ):
        super().__init__()
        owner = type(self).__name__
        _choice("feature", feature, FEATURES, owner)
        _choice("norm", norm, NORMS, owner)
        _choice("cost_volume", cost_volume, COST_VOLUMES, owner)
        _choice("head", head, HEADS, owner)
        ndepths = tuple(int(n) for n in ndepths)
        depth_interval_ratios = tuple(float(r) for r in depth_interval_ratios)
        if len(ndepths) != len(STAGES) or len(depth_interval_ratios) != len(STAGES):
            raise ValueError(
                f"{owner}: ndepths and depth_interval_ratios need {len(STAGES)} values each, "
                f"got {ndepths} and {depth_interval_ratios}"
            )
        if any(n < 8 or n % 8 for n in ndepths):
            raise ValueError(f"{owner}: ndepths must be positive multiples of 8 (3-D U-Net), got {ndepths}")
        if any(r <= 0 for r in depth_interval_ratios[1:]):
            raise ValueError(
                f"{owner}: depth_interval_ratios of stages 2-3 must be > 0, got {depth_interval_ratios}"
            )
        if cost_volume == "correlation" and not view_weight_channels:
            raise ValueError(
                f"{owner}: the correlation cost volume needs view_weight_channels, e.g. [8, 16, 8]"
            )
        if cost_volume == "variance" and view_weight_channels:
            raise ValueError(
                f"{owner}: view_weight_channels apply to the correlation cost volume only; set "
                f"them to null (None) with cost_volume='variance'"
            )
        self.ndepths = ndepths
        self.depth_interval_ratios = depth_interval_ratios
        self.per_sample_range = per_sample_range
        self.clamp_hypotheses = bool(clamp_hypotheses)
        self.cost_volume = cost_volume
        self.head = head
        view_weight_channels = tuple(int(c) for c in view_weight_channels) if view_weight_channels else None
        hparams = {
            "feature": feature,
            "norm": norm,
            "fmt": bool(fmt),
            "cost_volume": cost_volume,
            "view_weight_channels": list(view_weight_channels) if view_weight_channels else None,
            "head": head,
            "ndepths": list(ndepths),
            "depth_interval_ratios": list(depth_interval_ratios),
            "per_sample_range": per_sample_range,
            "cr_base_channels": cr_base_channels,
            "ws_per_output": ws_per_output,
            "clamp_hypotheses": self.clamp_hypotheses,
        }
        # The constructor arguments of the class actually built (a preset fixes some): type(self)(**hparams)
        # rebuilds the same network, and checkpoints store exactly these.
        own = inspect.signature(type(self).__init__).parameters
        self.hparams = {k: v for k, v in hparams.items() if k in own}

        # registration order = GC-MVSNet's reference state-dict order
        self.feature = build_feature_net(feature, norm)
        self.fmt = FMTWithPathway() if fmt else None
        in_channels = FEATURE_CHANNELS if cost_volume == "variance" else (1,) * len(STAGES)
        self.cost_regularization = nn.ModuleList(
            CostRegNet(c, cr_base_channels, ws_per_output=ws_per_output, norm=norm) for c in in_channels
        )
        self.view_weight_net = (
            PixelwiseNet(view_weight_channels, norm="bn" if norm == "bn" else "gn")
            if view_weight_channels
            else None
        )

    def forward(
        self, batch: dict[str, Tensor], pyramids: Sequence[dict[str, Tensor]] | None = None
    ) -> dict[str, dict[str, Tensor]]:
        """Depth of the reference view (view 0) at the three stages.

        Args:
            batch: the training batch of the conventions; uses ``imgs`` [B, N, 3, H, W] (all N views are
                fed to the network), ``intrinsics`` [B, V≥N, 3, 3] at full resolution, ``extrinsics``
                [B, V≥N, 4, 4] and ``depth_values`` [B, Ndepth].
            pyramids: the feature network's outputs of the N views (:meth:`pyramids` of ``imgs``), when
                already computed: inference reuses an image's across the reference views it serves.

        Returns:
            ``{stage: {"depth" [B, h, w], "confidence" [B, h, w], "prob_volume" [B, D, h, w],
            "depth_values" [B, D, h, w]}}`` for stage1 (H/4), stage2 (H/2), stage3 (H).
        """
        owner = type(self).__name__
        for key in ("imgs", "intrinsics", "extrinsics", "depth_values"):
            if key not in batch:
                raise KeyError(f"{owner}.forward: the batch has no {key!r} entry")
        imgs = batch["imgs"]
        n = imgs.shape[1]
        intrinsics, extrinsics = batch["intrinsics"][:, :n], batch["extrinsics"][:, :n]
        if intrinsics.shape[1] < n or extrinsics.shape[1] < n:
            raise ValueError(
                f"{owner}.forward: {n} images but only {intrinsics.shape[1]} intrinsics / "
                f"{extrinsics.shape[1]} extrinsics"
            )
        projs = [projection_matrix(scale_intrinsics(intrinsics, 1.0 / s), extrinsics) for s in STAGE_SCALES]
        return self.cascade(imgs, projs, batch["depth_values"], pyramids)

    def cascade(
        self,
        imgs: Tensor,
        projs: Sequence[Tensor],
        depth_values: Tensor,
        pyramids: Sequence[dict[str, Tensor]] | None = None,
    ) -> dict[str, dict[str, Tensor]]:
        """The network proper, given per-stage projection matrices.

        Args:
            imgs: [B, N, 3, H, W], view 0 = reference, H and W divisible by 32, N ≥ 2.
            projs: per stage, [B, N, 4, 4] projection matrices ``[[K_s·E[:3]], [0 0 0 1]]`` with K_s at
                that stage's resolution.
            depth_values: [B, Ndepth] file hypotheses; only the first and last values are used.
            pyramids: as :meth:`forward`.

        Returns:
            as :meth:`forward`.
        """
        _check_inputs(type(self).__name__, imgs, projs, depth_values)
        return self.depth_cascade(self.features(imgs, pyramids), projs, depth_values)

    def pyramids(self, imgs: Tensor) -> list[dict[str, Tensor]]:
        """The feature network on all B·N views.

        Without gradients one image per call: the full-resolution layers' memory stays bounded at test
        resolution, and in eval mode every layer is per image (GroupNorm, eval BatchNorm, convolutions), so
        an image's pyramid is the same whichever batch it comes in (what lets inference reuse it).

        Args:
            imgs: [B, N, 3, H, W].

        Returns:
            N dicts (view 0 = reference) ``{"stage1": [B, 32, H/4, W/4], "stage2": [B, 16, H/2, W/2],
            "stage3": [B, 8, H, W]}``.
        """
        b, n = imgs.shape[:2]
        flat = imgs.flatten(0, 1)
        if self.training or torch.is_grad_enabled():
            feats = self.feature(flat)
        else:
            singles = [self.feature(image) for image in flat.split(1)]
            feats = {k: torch.cat([f[k] for f in singles]) for k in singles[0]}
        return [{k: v.unflatten(0, (b, n))[:, i] for k, v in feats.items()} for i in range(n)]

    def features(
        self, imgs: Tensor, pyramids: Sequence[dict[str, Tensor]] | None = None
    ) -> list[dict[str, Tensor]]:
        """:meth:`pyramids` (unless given), then the FMT (if any).

        Args:
            imgs: [B, N, 3, H, W].
            pyramids: as :meth:`forward`.

        Returns:
            N dicts as :meth:`pyramids`.
        """
        views = list(self.pyramids(imgs) if pyramids is None else pyramids)
        if len(views) != imgs.shape[1]:
            raise ValueError(f"{type(self).__name__}: {imgs.shape[1]} images but {len(views)} pyramids")
        return views if self.fmt is None else self.fmt(views)

    def depth_cascade(
        self, views: Sequence[dict[str, Tensor]], projs: Sequence[Tensor], depth_values: Tensor
    ) -> dict[str, dict[str, Tensor]]:
        """The three cost-volume stages on given features.

        Args:
            views: N feature dicts as returned by :meth:`features`.
            projs, depth_values: as :meth:`cascade`.

        Returns:
            as :meth:`forward`.
        """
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
                depth_range = (depth_values[:, 0], depth_values[:, -1]) if self.clamp_hypotheses else None
                hypos = local_hypotheses(depth, ndepth, half_range, (height, width), (h, w), depth_range)

            volume, view_weights = self._cost_volume(s, views, projs[s], hypos, view_weights)
            cost = self.cost_regularization[s](volume)[:, 0]

            # at least fp32: under autocast the U-Net may return half precision
            prob_volume = torch.log_softmax(cost.to(torch.promote_types(cost.dtype, torch.float32)), 1).exp()
            if self.head == "wta":
                depth, confidence = winner_take_all(prob_volume, hypos)
            else:
                depth, confidence = soft_argmin(prob_volume, hypos), regression_confidence(prob_volume)
            outputs[stage] = {
                "depth": depth,
                "confidence": confidence,
                "prob_volume": prob_volume,
                "depth_values": hypos,
            }
        return outputs

    def _cost_volume(
        self,
        s: int,
        views: Sequence[dict[str, Tensor]],
        proj: Tensor,
        hypos: Tensor,
        view_weights: Tensor | None,
    ) -> tuple[Tensor, Tensor | None]:
        """Stage ``s``'s cost volume [B, C, D, h, w] and the view weights the next stages reuse (without
        gradient). The stacked source features and their similarities are freed on return, before the U-Net
        runs: at test resolution memory peaks in the U-Nets."""
        stage = STAGES[s]
        ref_feat = views[0][stage]
        src_feats = torch.stack([v[stage] for v in views[1:]], dim=1)
        if self.cost_volume == "variance":
            return variance_volume(ref_feat, src_feats, proj[:, 0], proj[:, 1:], hypos), None
        sims = source_similarities(ref_feat, src_feats, proj[:, 0], proj[:, 1:], hypos)
        if s == 0:
            b, n1, _, h, w = sims.shape
            weights = self.view_weight_net(sims.flatten(0, 1)).view(b, n1, h, w)
            view_weights = weights.detach()
        else:
            view_weights = upsample_view_weights(view_weights, hypos.shape[-2:])
            weights = view_weights
        return aggregate_views(sims, weights)[:, None], view_weights


def _check_inputs(owner: str, imgs: Tensor, projs: Sequence[Tensor], depth_values: Tensor) -> None:
    if imgs.dim() != 5 or imgs.shape[2] != 3:
        raise ValueError(f"{owner}: imgs must be [B, N, 3, H, W], got {tuple(imgs.shape)}")
    b, n, _, height, width = imgs.shape
    if n < 2:
        raise ValueError(f"{owner}: needs a reference and at least one source view, got N = {n}")
    if height % 32 or width % 32:
        raise ValueError(f"{owner}: image height and width must be divisible by 32, got {height}x{width}")
    if len(projs) != len(STAGES) or any(tuple(p.shape) != (b, n, 4, 4) for p in projs):
        raise ValueError(
            f"{owner}: need {len(STAGES)} projection tensors of shape {(b, n, 4, 4)}, "
            f"got {[tuple(p.shape) for p in projs]}"
        )
    if depth_values.dim() != 2 or depth_values.shape[0] != b or depth_values.shape[1] < 2:
        raise ValueError(f"{owner}: depth_values must be [B={b}, Ndepth>=2], got {tuple(depth_values.shape)}")
    if not torch.isfinite(depth_values).all():
        raise ValueError(f"{owner}: depth_values contains non-finite values")
