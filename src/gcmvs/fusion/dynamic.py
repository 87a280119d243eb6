"""The "dynamic" multi-level consistency filter of AA-RMVSNet, as run by TransMVSNet's and GC-MVSNet's
``dynamic_fusion.py`` (reference-implementation §6.4, evaluation-protocols §4.2).

Levels ``i = 2 … 10``: a source agrees at level ``i`` where ``dist < i·dist_base`` and ``rel < i·rel_base``
(defaults 1/4 px and 1/1300: from (0.5 px, 1/650) to (2.5 px, 1/130)). With ``n = 1 + S`` (S listed
sources) and ``count_i`` the sources agreeing at level ``i``, a pixel is geometrically consistent where

    count_10 >= thres_view   or   count_i >= i for some i in [2, n − 1]

(stricter agreement needs fewer views), and kept where also ``confidence > photo_threshold``. Its fused depth
averages the reference depth with the sources agreeing at level 10.

Quirks of the reference reproduced here:

- The loosest level (10) is the one that zeroes the reprojected depths and feeds the average and the first
  term: in the reference a loop variable left over from the level loop; the (1 px, 0.01) "vis" mask it also
  computes is unused.
- The first term uses ``thres_view`` (TransMVSNet / GC-MVSNet); AA-RMVSNet's original compares with ``n``,
  which no pixel can reach. With 10 sources and ``thres_view = 10`` it repeats the ``i = 10`` term.
- For DTU the reference hard-codes the photometric threshold to 0.3 whatever its argument says; here 0.3 is
  the DTU default of ``photo_threshold`` and an explicit value is honoured.

Choices: levels above 10 do not exist, so with more than 10 sources ``i`` stops at 10 (the reference's level
list has 9 entries and would index past it). Both level tests are evaluated as one,
``max(dist / dist_base, rel / rel_base) < i``, which differs from the two comparisons only for values within a
rounding error of a threshold.
"""

from __future__ import annotations

import torch
from torch import Tensor

from gcmvs.fusion.normal import below
from gcmvs.fusion.reproject import Reprojection

__all__ = ["DYNAMIC_DEFAULTS", "LEVELS", "dynamic_filter"]

#: The agreement levels i of the reference.
LEVELS = range(2, 11)

#: Per-dataset defaults. DTU: the hard-coded 0.3 and ``dfusion.sh``'s thres_view 5; Tanks and Temples:
#: GC-MVSNet ``test_tnt.sh`` (photo 0.0, thres_view 10; TransMVSNet's script uses 0.18 and 5).
DYNAMIC_DEFAULTS = {
    "dtu": {"photo_threshold": 0.3, "thres_view": 5},
    "tnt": {"photo_threshold": 0.0, "thres_view": 10},
}


def dynamic_filter(
    rp: Reprojection,
    ref_depth: Tensor,
    confidence: Tensor,
    *,
    photo_threshold: float = 0.3,
    thres_view: int = 5,
    dist_base: float = 0.25,
    rel_base: float = 1 / 1300,
) -> tuple[Tensor, Tensor]:
    """Keep mask and fused depth of reference pixels (module docstring).

    Args:
        rp: the reference's :func:`~gcmvs.fusion.reproject.reproject` through its S sources, ``[B, S, *]``
            (``*``: ``H, W``, or ``n`` chosen pixels of :func:`~gcmvs.fusion.reproject.reproject_pixels`).
        ref_depth: ``[B, *]`` reference depth (0 = none).
        confidence: ``[B, *]`` the reference's confidence map.
        photo_threshold: ``confidence > photo_threshold``.
        thres_view: sources needed at the loosest level.
        dist_base, rel_base: level ``i`` thresholds are ``i·dist_base`` px and ``i·rel_base``.

    Returns:
        ``keep`` ``[B, *]`` bool (never true where ``ref_depth <= 0``) and the fused depth ``[B, *]``.
    """
    # Agreeing at level i ⇔ dist < i·dist_base and rel < i·rel_base ⇔ level < i (up to rounding at the
    # thresholds): one float pass, then one comparison and one count per level.
    level = torch.maximum(rp.dist / dist_base, rp.rel / rel_base)
    top = LEVELS[-1]
    loose = below(level, top)  # 1.0 / 0.0 (normal.below)
    loose_count = loose.sum(1)
    geo = loose_count >= thres_view
    scratch = torch.empty_like(level)
    for i in range(LEVELS.start, min(rp.dist.shape[1], top) + 1):  # i in [2, n − 1], n = 1 + S, i <= 10
        geo |= (loose_count if i == top else below(level, i, scratch).sum(1)) >= i
    fused = (rp.depth * loose).sum(1).add_(ref_depth).div_(loose_count + 1)
    keep = geo & (confidence > photo_threshold) & (ref_depth > 0)
    return keep, fused
