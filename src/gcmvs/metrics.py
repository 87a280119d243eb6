"""Depth-map validation metrics as DDP-safe ``torchmetrics.Metric`` objects.

Two metrics score a predicted depth map ``pred`` [B, H, W] against the ground truth ``gt`` [B, H, W] on the
pixels selected by ``mask`` [B, H, W] (bool); every value is an error, so **lower is better** for all keys.

* :class:`DepthErrorMetric` (DTU): absolute depth error ``|pred - gt|`` in scene units (mm for DTU) —
  ``abs_err_{unit}`` (mean error) and ``pct_err_above_{t}{unit}`` (percentage 0..100 of scored pixels with
  error strictly greater than ``t``), e.g. ``abs_err_mm``, ``pct_err_above_2mm``, ``pct_err_above_14mm``.
* :class:`IntervalErrorMetric` (BlendedMVS, protocol of Darmon et al.): the same error divided by each
  sample's depth interval — ``epe_intervals`` (end-point error) and ``e{t}_pct_above_{t}_interval(s)``
  (percentage with error strictly above ``t`` intervals), e.g. ``e1_pct_above_1_interval``,
  ``e3_pct_above_3_intervals``.

Thresholds are formatted with ``{t:g}`` in the keys (``2.0`` -> ``2``, ``0.5`` -> ``0.5``).

Both metrics offer two reductions:

* ``reduction="image"``: each image's mean error and percentages first, then the mean over images, as the
  reference code averages (MVSNet_pytorch / GC-MVSNet ``compute_metrics_for_each_image``). Images with an
  empty mask are skipped: they count neither in the sums nor in the number of images.
* ``reduction="pixel"``: all scored pixels of all updates pooled, so each image weighs by its pixel count.

The states are float64 **sums** reduced with ``dist_reduce_fx="sum"``, so the values are exact under DDP
(and with :meth:`~torchmetrics.Metric.merge_state`) whatever the split of the images across processes.
``update`` casts its inputs to float64, loops over no images and never synchronises with the host.
With nothing scored at all, ``compute`` returns NaN for every key rather than raising.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from collections.abc import Sequence
from typing import Literal

import torch
from torch import Tensor
from torchmetrics import Metric

__all__ = ["DepthErrorMetric", "IntervalErrorMetric", "MaskedErrorMetric"]

Reduction = Literal["image", "pixel"]
_REDUCTIONS = ("image", "pixel")


class MaskedErrorMetric(Metric):
    """Mean and above-threshold percentages of a per-pixel error map ``err`` [B, H, W] on ``mask`` [B, H, W].

    Base of the concrete metrics: a subclass turns its inputs into ``err`` (float64, scene or interval
    units), passes it to :meth:`_accumulate` and names the outputs with :meth:`_mean_key` and
    :meth:`_threshold_key`. See the module docstring for the reductions.

    Args:
        thresholds: error thresholds (same units as ``err``), non-empty, positive, finite.
        reduction: ``"image"`` (mean of per-image values) or ``"pixel"`` (all scored pixels pooled).
    """

    full_state_update = False
    is_differentiable = False
    higher_is_better = False
    plot_lower_bound = 0.0

    def __init__(self, thresholds: Sequence[float], reduction: Reduction = "image", **kwargs) -> None:
        super().__init__(**kwargs)
        self.thresholds = self._check_thresholds(thresholds)
        if reduction not in _REDUCTIONS:
            raise ValueError(f"{self._name}: reduction must be one of {_REDUCTIONS}, got {reduction!r}")
        self.reduction = reduction
        n = len(self.thresholds)
        f64 = torch.float64
        if reduction == "image":
            self.add_state("sum_abs", torch.zeros((), dtype=f64), dist_reduce_fx="sum")  # Σ_img mean err
            self.add_state("sum_over", torch.zeros(n, dtype=f64), dist_reduce_fx="sum")  # Σ_img fraction > t
            self.add_state("n_images", torch.zeros((), dtype=f64), dist_reduce_fx="sum")  # non-empty only
        else:
            self.add_state("err_sum", torch.zeros((), dtype=f64), dist_reduce_fx="sum")
            self.add_state("over_count", torch.zeros(n, dtype=f64), dist_reduce_fx="sum")
            self.add_state("pixel_count", torch.zeros((), dtype=f64), dist_reduce_fx="sum")

    @property
    def _name(self) -> str:
        return type(self).__name__

    def _check_thresholds(self, thresholds: Sequence[float]) -> tuple[float, ...]:
        try:
            values = tuple(float(t) for t in thresholds)
        except (TypeError, ValueError):
            msg = f"{self._name}: thresholds must be a sequence of numbers, got {thresholds!r}"
            raise ValueError(msg) from None
        if not values:
            raise ValueError(f"{self._name}: thresholds must not be empty")
        if not all(math.isfinite(t) and t > 0 for t in values):
            raise ValueError(f"{self._name}: thresholds must be positive and finite, got {values}")
        if len({f"{t:g}" for t in values}) != len(values):
            # two thresholds printing alike would produce the same output key
            raise ValueError(f"{self._name}: thresholds must be distinct, got {values}")
        return values

    def _check_maps(self, pred: Tensor, gt: Tensor, mask: Tensor) -> None:
        """Validate ``pred``, ``gt`` [B, H, W] floating point and ``mask`` [B, H, W] bool, on one device."""
        for name, t in (("pred", pred), ("gt", gt), ("mask", mask)):
            if not isinstance(t, Tensor):
                raise ValueError(f"{self._name}: {name} must be a tensor, got {type(t).__name__}")
            if t.ndim != 3:
                raise ValueError(f"{self._name}: {name} must be [B, H, W], got shape {tuple(t.shape)}")
        if pred.shape != gt.shape or pred.shape != mask.shape:
            raise ValueError(
                f"{self._name}: pred {tuple(pred.shape)}, gt {tuple(gt.shape)} and mask "
                f"{tuple(mask.shape)} must have the same shape [B, H, W]"
            )
        if mask.dtype != torch.bool:
            raise ValueError(f"{self._name}: mask must be bool, got {mask.dtype}")
        for name, t in (("pred", pred), ("gt", gt)):
            if not t.is_floating_point():
                raise ValueError(f"{self._name}: {name} must be floating point, got {t.dtype}")
        if gt.device != pred.device or mask.device != pred.device:
            raise ValueError(
                f"{self._name}: pred, gt and mask must be on one device, got {pred.device}, "
                f"{gt.device} and {mask.device}"
            )

    def _accumulate(self, err: Tensor, mask: Tensor) -> None:
        """Add the error map ``err`` [B, H, W] (float64) on ``mask`` [B, H, W] (bool) to the sums."""
        # where, not multiplication: err may be inf/NaN outside the mask (e.g. invalid gt)
        err = torch.where(mask, err, 0.0)
        count = mask.sum(dim=(1, 2), dtype=torch.float64)  # [B]
        # [B, T]; unscored pixels hold 0 < t so they never count; a loop over the few thresholds keeps
        # memory at one [B, H, W] map
        over = torch.stack([(err > t).sum(dim=(1, 2), dtype=torch.float64) for t in self.thresholds], dim=1)
        err_sum = err.sum(dim=(1, 2))  # [B]
        if self.reduction == "image":
            # an empty image has zero numerators, so clamping its count to 1 adds exactly nothing
            denom = count.clamp(min=1.0)
            self.sum_abs += (err_sum / denom).sum()
            self.sum_over += (over / denom[:, None]).sum(dim=0)
            self.n_images += (count > 0).sum(dtype=torch.float64)
        else:
            self.err_sum += err_sum.sum()
            self.over_count += over.sum(dim=0)
            self.pixel_count += count.sum()

    @abstractmethod
    def _mean_key(self) -> str:
        """Output key of the mean error."""

    @abstractmethod
    def _threshold_key(self, t: float) -> str:
        """Output key of the percentage of errors above ``t``."""

    def compute(self) -> dict[str, Tensor]:
        """Return ``{mean key: 0-dim float64, threshold key: 0-dim float64 percentage 0..100, ...}``.

        Every value is NaN when no pixel (``"pixel"``) or no non-empty image (``"image"``) was scored.
        """
        if self.reduction == "image":
            mean, over, n = self.sum_abs, self.sum_over, self.n_images
        else:
            mean, over, n = self.err_sum, self.over_count, self.pixel_count
        # float64 0/0 is NaN: the documented value when nothing was scored
        pct = 100.0 * over / n
        out = {self._mean_key(): mean / n}
        out.update({self._threshold_key(t): pct[i] for i, t in enumerate(self.thresholds)})
        return out


class DepthErrorMetric(MaskedErrorMetric):
    """DTU depth metrics on the absolute error ``|pred - gt|`` in scene units (mm for DTU); lower is better.

    ``compute()`` keys: ``abs_err_{unit}`` (mean absolute error) and ``pct_err_above_{t:g}{unit}`` for each
    threshold ``t`` (percentage 0..100 of scored pixels with error strictly greater than ``t``), e.g.
    ``abs_err_mm``, ``pct_err_above_2mm``. All NaN if nothing was scored.

    Args:
        thresholds: error thresholds in ``unit``, non-empty, positive.
        unit: suffix of the keys, the unit of the depth maps.
        reduction: ``"image"`` (mean over non-empty images of per-image values, as the reference code) or
            ``"pixel"`` (all scored pixels pooled).
        kwargs: passed to :class:`torchmetrics.Metric`.
    """

    def __init__(
        self,
        thresholds: Sequence[float] = (2.0, 4.0, 8.0, 14.0, 20.0),
        unit: str = "mm",
        reduction: Reduction = "image",
        **kwargs,
    ) -> None:
        if not isinstance(unit, str) or not unit or any(c.isspace() for c in unit):
            raise ValueError(
                f"DepthErrorMetric: unit must be a non-empty string without spaces, got {unit!r}"
            )
        super().__init__(thresholds, reduction, **kwargs)
        self.unit = unit

    def update(self, pred: Tensor, gt: Tensor, mask: Tensor) -> None:
        """Score ``pred`` [B, H, W] against ``gt`` [B, H, W] on ``mask`` [B, H, W] (bool); any float dtype."""
        self._check_maps(pred, gt, mask)
        self._accumulate((pred.to(torch.float64) - gt.to(torch.float64)).abs(), mask)

    def _mean_key(self) -> str:
        return f"abs_err_{self.unit}"

    def _threshold_key(self, t: float) -> str:
        return f"pct_err_above_{t:g}{self.unit}"


class IntervalErrorMetric(MaskedErrorMetric):
    """BlendedMVS metrics (Darmon et al.) on ``|pred - gt| / depth_interval``, in intervals; lower is better.

    ``compute()`` keys: ``epe_intervals`` (mean end-point error) and ``e{t:g}_pct_above_{t:g}_interval``
    (``..._intervals`` for t != 1) for each threshold ``t`` — with the default thresholds
    ``e1_pct_above_1_interval`` and ``e3_pct_above_3_intervals``: the percentage 0..100 of scored pixels with
    error strictly **above** ``t`` intervals. The reference code logs ``less1``/``less3``, the fraction
    strictly below; ``e = 100·(1 − less)`` up to the pixels whose error equals the threshold exactly, which
    count in neither. All NaN if nothing was scored.

    Args:
        thresholds: error thresholds in depth intervals, non-empty, positive.
        reduction: ``"image"`` (mean over non-empty images of per-image values) or ``"pixel"`` (all scored
            pixels pooled).
        kwargs: passed to :class:`torchmetrics.Metric`.
    """

    def __init__(
        self, thresholds: Sequence[float] = (1.0, 3.0), reduction: Reduction = "image", **kwargs
    ) -> None:
        super().__init__(thresholds, reduction, **kwargs)

    def update(self, pred: Tensor, gt: Tensor, mask: Tensor, depth_interval: Tensor) -> None:
        """Score ``pred`` [B, H, W] against ``gt`` [B, H, W] on ``mask`` [B, H, W] (bool), the error of
        sample b divided by ``depth_interval[b]`` ([B], positive: not checked, that would synchronise)."""
        self._check_maps(pred, gt, mask)
        if not isinstance(depth_interval, Tensor):
            raise ValueError(
                f"{self._name}: depth_interval must be a tensor, got {type(depth_interval).__name__}"
            )
        if depth_interval.shape != pred.shape[:1]:
            raise ValueError(
                f"{self._name}: depth_interval must be [B] = [{pred.shape[0]}], got shape "
                f"{tuple(depth_interval.shape)}"
            )
        if not depth_interval.is_floating_point():
            raise ValueError(
                f"{self._name}: depth_interval must be floating point, got {depth_interval.dtype}"
            )
        if depth_interval.device != pred.device:
            raise ValueError(
                f"{self._name}: depth_interval is on {depth_interval.device}, pred on {pred.device}"
            )
        interval = depth_interval.to(torch.float64)[:, None, None]
        self._accumulate((pred.to(torch.float64) - gt.to(torch.float64)).abs() / interval, mask)

    def _mean_key(self) -> str:
        return "epe_intervals"

    def _threshold_key(self, t: float) -> str:
        return f"e{t:g}_pct_above_{t:g}_interval{'' if t == 1 else 's'}"
