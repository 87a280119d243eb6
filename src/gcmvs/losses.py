"""Multi-stage depth losses: (GC-weighted) cross-entropy or focal loss over the hypotheses; smooth-L1.

Every loss here is a per-pixel map ``l`` [B, h, w] at each stage s, optionally multiplied by the
geometric-consistency penalty ``xi`` (ξp, no gradient), reduced over the valid pixels; the stages are summed
with ``stage_weights``::

    L_s = mean_b[ Σ_hw mask·xi·l / (Σ_hw mask + 1e-6) ]   reduction="per_sample"  (GC-MVSNet reference)
    L_s = Σ_bhw mask·xi·l / Σ_bhw mask                      reduction="pooled"  (CasMVSNet, TransMVSNet)
    total = Σ_s w_s · L_s

The normaliser is the **count** of valid pixels, not the sum of the weights, so the penalty raises the loss
(up to ``max_penalty`` times) instead of only redistributing it. The two reductions coincide for batch size 1
(the reference DTU setting) or when all samples have the same number of valid pixels; otherwise "pooled"
weighs each image by its valid count and "per_sample" weighs images equally (an image without valid pixels
then adds a 0 to the batch mean).

Inputs follow docs/conventions.md: ``outputs[stage]`` holds ``depth`` [B, h, w], ``prob_volume``
[B, D, h, w] and ``depth_values`` [B, D, h, w]; ``batch["depth"][stage]`` and ``batch["mask"][stage]`` are
the ground truth.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = [
    "PROB_EPS",
    "COUNT_EPS",
    "CrossEntropyLoss",
    "DepthRegressionLoss",
    "MultiStageLoss",
    "PenaltyFn",
    "focal_cross_entropy",
    "gt_plane_index",
    "in_hypothesis_range",
    "masked_mean",
]

log = logging.getLogger(__name__)

PROB_EPS = 1e-6  # inside log(p + eps), as the reference
COUNT_EPS = 1e-6  # added to the per-sample valid count, as the reference

Reduction = Literal["per_sample", "pooled"]
# (stage, depth [B, h, w], batch) -> (xi [B, h, w], stats {name: 0-dim tensor}), e.g. consistency.GCPenalty
PenaltyFn = Callable[[str, Tensor, Mapping], tuple[Tensor, Mapping[str, Tensor]]]


def _at_least_float32(x: Tensor) -> Tensor:
    # half-precision log/pow lose the 1e-6 floor and small losses; float64 stays float64
    return x.to(torch.promote_types(x.dtype, torch.float32))


def gt_plane_index(depth_values: Tensor, depth_gt: Tensor) -> Tensor:
    """Index of the hypothesis nearest to the ground truth, ``argmin_d |depth_values[:, d] - depth_gt|``.

    Ties go to the lower index; ground truth outside the hypothesis range snaps to the first/last plane.

    Args:
        depth_values: [B, D, h, w] hypotheses (or [B, D, 1, 1], broadcast).
        depth_gt: [B, h, w].

    Returns:
        [B, h, w] int64 in [0, D).
    """
    return (depth_values - depth_gt.unsqueeze(1)).abs().argmin(dim=1)


def in_hypothesis_range(depth_values: Tensor, depth_gt: Tensor) -> Tensor:
    """Whether the ground truth lies in ``[min_d, max_d]`` of the pixel's hypotheses.

    Args:
        depth_values: [B, D, h, w] hypotheses (or [B, D, 1, 1], broadcast).
        depth_gt: [B, h, w].

    Returns:
        [B, h, w] bool.
    """
    return (depth_gt >= depth_values.amin(dim=1)) & (depth_gt <= depth_values.amax(dim=1))


def focal_cross_entropy(
    prob_volume: Tensor, index: Tensor, gamma: float = 0.0, eps: float = PROB_EPS
) -> Tensor:
    """Per-pixel ``-(1 - p)^gamma · log(p + eps)`` with ``p`` the probability of the ground-truth plane.

    Equal to ``-Σ_d onehot_d · log(prob_d + eps)`` for ``gamma = 0``; the probability is gathered, no one-hot
    volume is built.

    Args:
        prob_volume: [B, D, h, w] probabilities (softmax over D).
        index: [B, h, w] int64 ground-truth plane.
        gamma: focusing exponent ≥ 0; 0 is the plain cross-entropy.
        eps: added to ``p`` inside the log.

    Returns:
        [B, h, w], at least float32.
    """
    p = _at_least_float32(prob_volume.gather(1, index.unsqueeze(1)).squeeze(1))
    loss = -torch.log(p + eps)
    if gamma != 0:
        # clamp: rounding can push p a hair above 1, and a negative base breaks fractional powers
        loss = loss * (1 - p).clamp_min(0) ** gamma
    return loss


def masked_mean(
    values: Tensor, mask: Tensor, weight: Tensor | None = None, reduction: Reduction = "per_sample"
) -> Tensor:
    """Mean of ``weight · values`` over the valid pixels, normalised by the valid count (module docstring).

    Invalid pixels are selected away (not multiplied by 0), so non-finite values there reach neither the
    result nor its gradient. An empty mask gives 0, still attached to the graph of ``values``.

    Args:
        values: [B, h, w].
        mask: [B, h, w] bool.
        weight: [B, h, w] or None (= 1).
        reduction: "per_sample" (mean over b of per-sample means) or "pooled" (all valid pixels of the batch).

    Returns:
        0-dim tensor.
    """
    if weight is not None:
        values = values * weight
    summed = torch.where(mask, values, 0).flatten(1).sum(1)  # [B]
    count = mask.flatten(1).sum(1).to(summed.dtype)  # [B]
    if reduction == "per_sample":
        return (summed / (count + COUNT_EPS)).mean()
    return summed.sum() / count.sum().clamp_min(1)


def _lookup(mapping: Mapping, key: str, where: str) -> Tensor:
    if key not in mapping:
        raise KeyError(f"loss: {where} has no {key!r} (keys: {sorted(mapping)})")
    return mapping[key]


def _check_map(name: str, x: Tensor, shape: torch.Size) -> None:
    if x.shape != shape:
        raise ValueError(f"loss: {name} has shape {tuple(x.shape)}, expected {tuple(shape)} ([B, h, w])")


class MultiStageLoss(nn.Module):
    """Stage loop shared by all losses: GC penalty, masked reduction, stage weights, input checks and logs.

    Subclasses define :meth:`pixel_loss`. ``forward(outputs, batch)`` returns ``(total_loss, logs)``;
    ``logs`` holds detached 0-dim tensors: ``loss`` (total), ``loss_unweighted`` (Σ_s L_s) and, per stage s,
    ``{s}/loss``, ``{s}/epe`` (|depth − gt| over the ground-truth mask, same reduction as the loss) and, with
    a penalty, ``{s}/mean_penalty`` (ξp over the ground-truth mask) and ``{s}/gc_{name}`` for each stat the
    penalty returns; ``mean_penalty`` is the last stage's, the reference's logged ``geo_weights``.

    A non-finite ground-truth value anywhere in the map (conventions: 0 marks invalid depth) raises
    ``ValueError``, as does a non-finite penalty; a stage whose mask is empty for some or all samples logs a
    warning and those samples add 0.

    Args:
        stage_weights: one weight per stage, stage i+1 ↔ ``"stage{i+1}"``; the paper uses (1, 1, 2).
        penalty: ``penalty(stage, depth, batch) -> (xi [B, h, w], stats)``, called with the detached stage
            depth, or None for no GC weighting. ``xi`` is detached before use.
        reduction: "per_sample" or "pooled" (module docstring).
    """

    def __init__(
        self,
        stage_weights: Sequence[float] = (1.0, 1.0, 2.0),
        penalty: PenaltyFn | None = None,
        reduction: Reduction = "per_sample",
    ) -> None:
        super().__init__()
        weights = tuple(float(w) for w in stage_weights)
        if not weights or not all(w >= 0 and w < float("inf") for w in weights):
            raise ValueError(f"loss: stage_weights must be non-empty, finite and >= 0, got {weights}")
        if reduction not in ("per_sample", "pooled"):
            raise ValueError(f"loss: reduction must be 'per_sample' or 'pooled', got {reduction!r}")
        if penalty is not None and not callable(penalty):
            raise TypeError(f"loss: penalty must be callable (stage, depth, batch) or None, got {penalty!r}")
        self.stage_weights = weights
        self.penalty = penalty
        self.reduction = reduction

    @property
    def stages(self) -> tuple[str, ...]:
        return tuple(f"stage{i + 1}" for i in range(len(self.stage_weights)))

    def pixel_loss(self, out: Mapping[str, Tensor], depth_gt: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
        """Per-pixel loss of one stage.

        Args:
            out: that stage's model outputs.
            depth_gt: [B, h, w] ground truth.
            mask: [B, h, w] bool valid ground truth.

        Returns:
            ``(loss [B, h, w], mask [B, h, w])``: the mask may be narrowed (e.g. out-of-range ground truth).
        """
        raise NotImplementedError

    def forward(
        self, outputs: Mapping[str, Mapping[str, Tensor]], batch: Mapping
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Weighted multi-stage loss.

        Args:
            outputs: ``{stage: {"depth": [B, h, w], ...}}`` from the model.
            batch: the training batch, with ``batch["depth"][stage]``, ``batch["mask"][stage]`` [B, h, w].

        Returns:
            ``(total_loss, logs)``: 0-dim tensor with gradient, dict of detached 0-dim tensors.
        """
        total: Tensor | float = 0.0
        unweighted: Tensor | float = 0.0
        logs: dict[str, Tensor] = {}
        checks = []  # per stage [non-finite gt, non-finite penalty, empty samples]; one host sync at the end
        for stage, weight in zip(self.stages, self.stage_weights, strict=True):
            out = _lookup(outputs, stage, "outputs")
            depth = _lookup(out, "depth", f"outputs[{stage!r}]")
            depth_gt = _lookup(_lookup(batch, "depth", "batch"), stage, "batch['depth']")
            gt_mask = _lookup(_lookup(batch, "mask", "batch"), stage, "batch['mask']")
            gt_mask = gt_mask if gt_mask.dtype == torch.bool else gt_mask > 0.5
            _check_map(f"batch['depth'][{stage!r}]", depth_gt, depth.shape)
            _check_map(f"batch['mask'][{stage!r}]", gt_mask, depth.shape)

            pixel, mask = self.pixel_loss(out, depth_gt, gt_mask)
            xi = None
            if self.penalty is not None:
                with torch.no_grad():  # the penalty is a weight: never build a graph through it
                    xi, stats = self.penalty(stage, depth.detach(), batch)
                xi = xi.detach()
                _check_map(f"GC penalty at {stage}", xi, depth.shape)
            stage_loss = masked_mean(pixel, mask, xi, self.reduction)
            total = total + weight * stage_loss
            unweighted = unweighted + stage_loss

            with torch.no_grad():
                checks.append(
                    torch.stack(
                        [
                            (~torch.isfinite(depth_gt)).sum(),
                            torch.zeros((), dtype=torch.long, device=depth.device)
                            if xi is None
                            else (~torch.isfinite(xi)).sum(),
                            (~mask.flatten(1).any(1)).sum(),
                        ]
                    )
                )
                logs[f"{stage}/loss"] = stage_loss.detach()
                err = (_at_least_float32(depth) - depth_gt).abs()
                logs[f"{stage}/epe"] = masked_mean(err, gt_mask, None, self.reduction)
                if xi is not None:
                    mean_xi = masked_mean(_at_least_float32(xi), gt_mask, None, self.reduction)
                    logs[f"{stage}/mean_penalty"] = mean_xi
                    logs.update({f"{stage}/gc_{k}": v.detach() for k, v in stats.items()})

        batch_size = len(depth)
        for stage, (bad_gt, bad_xi, empty) in zip(self.stages, torch.stack(checks).tolist(), strict=True):
            if bad_gt:
                raise ValueError(
                    f"loss: batch['depth'][{stage!r}] has {bad_gt} non-finite values "
                    "(invalid depth must be 0)"
                )
            if bad_xi:
                raise ValueError(f"loss: the GC penalty at {stage} has {bad_xi} non-finite values")
            if empty:
                log.warning(
                    "loss: %d of %d samples have no valid pixels at %s; they add 0 to the loss",
                    empty,
                    batch_size,
                    stage,
                )
        logs["loss"] = total.detach()
        logs["loss_unweighted"] = unweighted.detach()
        last = f"{self.stages[-1]}/mean_penalty"
        if last in logs:
            logs["mean_penalty"] = logs[last]
        return total, logs


class CrossEntropyLoss(MultiStageLoss):
    """Cross-entropy over the depth hypotheses (GC-MVSNet), or focal loss (TransMVSNet) with ``gamma > 0``.

    The ground-truth class is the nearest hypothesis (:func:`gt_plane_index`); the per-pixel loss is
    :func:`focal_cross_entropy` of ``outputs[stage]["prob_volume"]``. Defaults reproduce the reference:
    γ = 0 (TransMVSNet's paper uses γ = 2 on BlendedMVS, its code 0), out-of-range ground truth snapped to the
    edge plane, per-sample reduction (TransMVSNet pools the batch), stage weights (1, 1, 2).

    Args:
        stage_weights, penalty, reduction: see :class:`MultiStageLoss`.
        gamma: focusing exponent ≥ 0.
        out_of_range: "snap" (supervise the edge plane, reference) or "mask" (drop ground truth outside
            ``[min_d, max_d]`` of the pixel's hypotheses; those pixels leave the valid count too).
    """

    def __init__(
        self,
        stage_weights: Sequence[float] = (1.0, 1.0, 2.0),
        penalty: PenaltyFn | None = None,
        reduction: Reduction = "per_sample",
        gamma: float = 0.0,
        out_of_range: Literal["snap", "mask"] = "snap",
    ) -> None:
        super().__init__(stage_weights, penalty, reduction)
        if not 0 <= gamma < float("inf"):
            raise ValueError(f"loss: gamma must be finite and ≥ 0, got {gamma}")
        if out_of_range not in ("snap", "mask"):
            raise ValueError(f"loss: out_of_range must be 'snap' or 'mask', got {out_of_range!r}")
        self.gamma = float(gamma)
        self.out_of_range = out_of_range

    def pixel_loss(self, out: Mapping[str, Tensor], depth_gt: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
        prob = _lookup(out, "prob_volume", "stage outputs")
        hyp = _lookup(out, "depth_values", "stage outputs")
        if prob.dim() != 4 or prob.shape[:1] + prob.shape[2:] != depth_gt.shape:
            raise ValueError(
                f"loss: prob_volume has shape {tuple(prob.shape)}, expected [B, D, h, w] with "
                f"[B, h, w] = {tuple(depth_gt.shape)}"
            )
        if hyp.dim() != 4 or hyp.shape[:2] != prob.shape[:2]:
            raise ValueError(
                f"loss: depth_values has shape {tuple(hyp.shape)}, "
                f"expected [B, D, h, w] = {tuple(prob.shape)}"
            )
        if self.out_of_range == "mask":
            mask = mask & in_hypothesis_range(hyp, depth_gt)
        return focal_cross_entropy(prob, gt_plane_index(hyp, depth_gt), self.gamma), mask


class DepthRegressionLoss(MultiStageLoss):
    """Smooth-L1 (L1 for ``beta = 0``) between ``outputs[stage]["depth"]`` and the ground truth, as CasMVSNet.

    CasMVSNet computes ``smooth_l1_loss(depth[mask], gt[mask], beta=1)`` per stage, i.e.
    ``reduction="pooled"`` (the default here), with stage weights (0.5, 1, 2) by default. The depth must be
    differentiable (soft-argmin): a winner-takes-all depth next to a probability volume that requires a
    gradient is an error, since the loss would train nothing.

    Args:
        stage_weights, penalty, reduction: see :class:`MultiStageLoss`.
        beta: smooth-L1 transition point in scene units (quadratic below, linear above); 0 gives L1.
    """

    def __init__(
        self,
        stage_weights: Sequence[float] = (0.5, 1.0, 2.0),
        penalty: PenaltyFn | None = None,
        reduction: Reduction = "pooled",
        beta: float = 1.0,
    ) -> None:
        super().__init__(stage_weights, penalty, reduction)
        if not 0 <= beta < float("inf"):
            raise ValueError(f"loss: beta must be finite and ≥ 0, got {beta}")
        self.beta = float(beta)

    def pixel_loss(self, out: Mapping[str, Tensor], depth_gt: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
        depth = out["depth"]
        prob = out.get("prob_volume")
        if torch.is_grad_enabled() and not depth.requires_grad and prob is not None and prob.requires_grad:
            # The network trains but its depth is a winner-takes-all gather: this loss would train nothing.
            raise ValueError(
                "loss=smooth_l1 needs a differentiable depth, but outputs[...]['depth'] has no "
                "gradient (a winner-takes-all head): use a regression head (model=casmvsnet, "
                "or CascadeMVSNet(head='regression')) or a classification loss (loss=ce|focal)"
            )
        dtype = torch.promote_types(torch.promote_types(depth.dtype, depth_gt.dtype), torch.float32)
        loss = F.smooth_l1_loss(depth.to(dtype), depth_gt.to(dtype), reduction="none", beta=self.beta)
        return loss, mask
