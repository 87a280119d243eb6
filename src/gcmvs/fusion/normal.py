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

__all__ = ["NORMAL_DEFAULTS", "below", "normal_filter"]

#: GC-MVSNet ``test.py`` defaults (DTU): confidence above 0.03 (on the 3-stage product), 5 agreeing sources.
NORMAL_DEFAULTS = {"conf": 0.03, "thres_view": 5}


def below(x: Tensor, threshold: float, out: Tensor | None = None) -> Tensor:
    """``x < threshold`` as 1.0 / 0.0 in the dtype of ``x`` (into ``out`` when given).

    A comparison into a bool tensor runs a scalar loop on the CPU; into the input's dtype it is vectorised
    (about 5x faster), and the filters' counts and masked sums then stay in that dtype: counts of ones are
    exact (up to 2**24 sources in float32), ``depth · 1.0`` is ``depth``.
    """
    return torch.lt(x, threshold, out=torch.empty_like(x) if out is None else out)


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
    agree = below(rp.dist, pixel_thresh).mul_(below(rp.rel, rel_thresh))  # 1.0 where both hold
    count = agree.sum(1)
    fused = (rp.depth * agree).sum(1).add_(ref_depth).div_(count + 1)
    keep = (count >= thres_view) & (confidence > conf) & (ref_depth > 0)
    return keep, fused
