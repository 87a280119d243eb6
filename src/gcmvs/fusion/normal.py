"""The "normal" filter of MVSNet → CasMVSNet → TransMVSNet → GC-MVSNet ``test.py::filter_depth``
(reference-implementation §6.2, evaluation-protocols §4.1).

A source view agrees with a reference pixel where ``dist < 1`` px and ``rel < 0.01`` (strict, hard-coded
in the reference; parameters here). A pixel is kept where at least ``thres_view`` of the listed sources agree
and its confidence exceeds ``conf``; its fused depth is the mean of the reference depth and the agreeing
reprojected depths. Every reference view contributes its kept pixels (no de-duplication across views, as
the reference).
"""

from __future__ import annotations

import torch
from torch import Tensor

from gcmvs.fusion.reproject import Reprojection

__all__ = ["NORMAL_DEFAULTS", "count_true", "normal_filter"]

#: GC-MVSNet ``test.py`` defaults (DTU): confidence above 0.03 (on the 3-stage product), 5 agreeing sources.
NORMAL_DEFAULTS = {"conf": 0.03, "thres_view": 5}


def count_true(mask: Tensor) -> Tensor:
    """``[B, S, *]`` bool → ``[B, *]`` int16 number of true sources (S ≤ 255).

    Summed as uint8 over a uint8 view: no bool → integer copy of the whole mask (2–3x faster on the CPU).
    """
    if mask.shape[1] > 255:
        raise ValueError(f"fusion: at most 255 source views per reference view, got {mask.shape[1]}")
    return mask.view(torch.uint8).sum(1, dtype=torch.uint8).to(torch.int16)


def normal_filter(
    rp: Reprojection,
    ref_depth: Tensor,
    confidence: Tensor,
    *,
    conf: float = 0.03,
    thres_view: int = 5,
    pixel_thresh: float = 1.0,
    rel_thresh: float = 0.01,
) -> tuple[Tensor, Tensor]:
    """Keep mask and fused depth of reference pixels.

    Args:
        rp: the reference's :func:`~gcmvs.fusion.reproject.reproject` through its S sources, ``[B, S, *]``
            (``*``: ``H, W``, or ``n`` chosen pixels of :func:`~gcmvs.fusion.reproject.reproject_pixels`).
        ref_depth: ``[B, *]`` reference depth (0 = none).
        confidence: ``[B, *]`` the reference's confidence map.
        conf: photometric threshold, ``confidence > conf``.
        thres_view: agreeing sources needed.
        pixel_thresh, rel_thresh: agreement thresholds (reference: 1 px, 0.01).

    Returns:
        ``keep`` ``[B, *]`` bool (never true where ``ref_depth <= 0``; the reference would keep such pixels
        only with ``thres_view = 0``, as points at the camera centre) and the fused depth ``[B, *]``.
    """
    agree = (rp.dist < pixel_thresh) & (rp.rel < rel_thresh)
    count = count_true(agree)
    fused = (rp.depth * agree).sum(1).add_(ref_depth).div_(count + 1)
    keep = (count >= thres_view) & (confidence > conf) & (ref_depth > 0)
    return keep, fused
