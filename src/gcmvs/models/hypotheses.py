"""Depth hypotheses of the cascade (reference ``get_depth_range_samples``), in the reference's float32 order.

Stage 1 spans each sample's file range uniformly. Later stages are centred on the previous stage's (detached)
depth, bilinearly upsampled to full resolution, with half-width ``(n/2)·r_s·interval`` and no clamping (the
reference; ``depth_range`` shifts each window into the file range instead), then resampled to the stage
resolution with ``trilinear`` interpolation (a 2×2 box average at stage 2, identity at stage 3).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["base_interval", "local_hypotheses", "uniform_hypotheses"]


def _planes(start: Tensor, stop: Tensor, num_planes: int) -> Tensor:
    """``start + k·((stop − start)/(n − 1))``, k = 0…n−1, on a new dim 1: [B, *S] -> [B, n, *S]."""
    k = torch.arange(num_planes, device=start.device, dtype=start.dtype)
    k = k.view(1, num_planes, *([1] * (start.dim() - 1)))
    step = (stop - start) / (num_planes - 1)
    return start[:, None] + k * step[:, None]


def base_interval(depth_values: Tensor, per_sample: bool = False) -> float | Tensor:
    """The interval that scales the stage-2/3 ranges: ``(last − first) / Ndepth`` of the file hypotheses.

    The numerator spans Ndepth − 1 gaps, so this is (Ndepth − 1)/Ndepth of the file interval (as the
    reference computes it).

    Args:
        depth_values: [B, Ndepth] file hypotheses.
        per_sample: ``False`` (reference) takes batch element 0 for the whole batch and returns a Python float
            (computed in double, then cast to float32 by the tensor ops that use it, as the reference does);
            ``True`` returns each sample's own value, a [B] tensor.
    """
    if per_sample:
        return (depth_values[:, -1] - depth_values[:, 0]) / depth_values.shape[1]
    return (float(depth_values[0, -1]) - float(depth_values[0, 0])) / depth_values.shape[1]


def uniform_hypotheses(depth_values: Tensor, num_planes: int, height: int, width: int) -> Tensor:
    """Stage-1 planes: ``num_planes`` values from each sample's first to last file hypothesis, inclusive.

    The reference builds them at full resolution and resamples to the stage size; a per-plane constant map is
    unchanged by that resampling (bit for bit), so they are built at ``height × width`` directly.

    Args:
        depth_values: [B, Ndepth] file hypotheses.

    Returns:
        [B, num_planes, height, width].
    """
    planes = _planes(depth_values[:, 0], depth_values[:, -1], num_planes)
    return planes[:, :, None, None].expand(-1, -1, height, width).contiguous()


def local_hypotheses(
    prev_depth: Tensor,
    num_planes: int,
    half_range: float | Tensor,
    full_size: tuple[int, int],
    stage_size: tuple[int, int],
    depth_range: tuple[Tensor, Tensor] | None = None,
) -> Tensor:
    """Stage-2/3 planes centred on the previous stage's depth.

    Args:
        prev_depth: [B, h', w'] previous-stage depth (detached here: no gradient flows through hypotheses).
        num_planes: n.
        half_range: ``(n/2)·r_s·interval``: a float, or a [B] tensor for per-sample intervals.
        full_size: (H, W) of the input image, where the reference builds the planes.
        stage_size: (h, w) of this stage.
        depth_range: ``None`` (reference: no clamping) or per-sample ``(depth_min [B], depth_max [B])``: each
            window keeps its width and spacing but is shifted to lie inside the range (starting at depth_min
            where the window is wider than the range).

    Returns:
        [B, n, h, w]: n planes evenly spaced from ``cur − half_range`` to ``cur + half_range``.
    """
    cur = F.interpolate(prev_depth.detach()[:, None], size=full_size, mode="bilinear", align_corners=False)[
        :, 0
    ]
    if isinstance(half_range, Tensor):
        half_range = half_range.to(cur.dtype).view(-1, 1, 1)
    low, high = cur - half_range, cur + half_range  # the reference's float32 order, kept bit for bit
    if depth_range is not None:
        dmin, dmax = (d.to(cur.dtype).view(-1, 1, 1) for d in depth_range)
        shifted = torch.maximum(torch.minimum(low, dmax - 2 * half_range), dmin)
        high = torch.where(shifted == low, high, shifted + 2 * half_range)  # fitting windows stay as they are
        low = shifted
    planes = _planes(low, high, num_planes)
    if tuple(stage_size) == tuple(full_size):
        return planes
    return F.interpolate(
        planes[:, None], size=(num_planes, *stage_size), mode="trilinear", align_corners=False
    )[:, 0]
