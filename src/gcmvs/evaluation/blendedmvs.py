"""BlendedMVS depth-map metrics (protocol of Darmon et al., "Deep MVS gone wild").

Each predicted depth map is upsampled to the ground-truth size (576 × 768 for the low-res images) with
``F.interpolate(mode="bilinear", align_corners=False)``, as that protocol does; errors are in depth intervals
(the cam file's ``DEPTH_INTERVAL`` = (max − min) / 128). Per image: EPE = mean error, e1 / e3 = percentage of
pixels with error strictly above 1 / 3 intervals; then the mean over images. The arithmetic is
:class:`gcmvs.metrics.IntervalErrorMetric` with ``reduction="image"``, so the keys are its keys.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from gcmvs.atomic import write_json
from gcmvs.data.io import EVAL_NUM_DEPTH, read_cam, read_depth
from gcmvs.metrics import IntervalErrorMetric

__all__ = [
    "BLENDEDMVS_SIZE",
    "SCORES_FILE",
    "evaluate_depth_maps",
    "score_blendedmvs",
    "upsample_depth",
    "write_blendedmvs_scores",
]

BLENDEDMVS_SIZE = (576, 768)  # H, W of the low-res BlendedMVS ground truth
SCORES_FILE = "blendedmvs_scores.json"

ArrayLike = np.ndarray | torch.Tensor


def _as_map(x: ArrayLike, what: str, index: int) -> torch.Tensor:
    t = torch.as_tensor(x)
    if t.ndim != 2:
        raise ValueError(
            f"evaluate_depth_maps: {what} of pair {index} must be [H, W], got shape {tuple(t.shape)}"
        )
    return t


def upsample_depth(depth: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """[h, w] depth → [H, W] float64, bilinear with ``align_corners=False`` (as is if already that size)."""
    depth = depth.to(torch.float64)
    if tuple(depth.shape) == tuple(size):
        return depth
    return F.interpolate(depth[None, None], size=size, mode="bilinear", align_corners=False)[0, 0]


def evaluate_depth_maps(
    pairs: Iterable[tuple[ArrayLike, ArrayLike, ArrayLike, float]],
    out_size: tuple[int, int] = BLENDEDMVS_SIZE,
) -> dict[str, float]:
    """Score predicted depth maps against the BlendedMVS ground truth.

    Args:
        pairs: ``(pred [h, w], gt [H, W], mask [H, W] bool, depth_interval)`` per image (numpy or torch);
            the protocol's mask is ``depth_min < gt < depth_max``.
        out_size: the ground-truth size ``(H, W)``, to which every prediction is upsampled.

    Returns:
        ``epe_intervals``, ``e1_pct_above_1_interval``, ``e3_pct_above_3_intervals`` (percentages 0..100) and
        ``n_images`` (images with a non-empty mask; the others are skipped). NaN values if none.
    """
    metric = IntervalErrorMetric(thresholds=(1.0, 3.0), reduction="image")
    for i, (pred, gt, mask, interval) in enumerate(pairs):
        pred, gt, mask = _as_map(pred, "pred", i), _as_map(gt, "gt", i), _as_map(mask, "mask", i)
        if tuple(gt.shape) != tuple(out_size) or mask.shape != gt.shape:
            raise ValueError(
                f"evaluate_depth_maps: pair {i}: gt {tuple(gt.shape)} and mask "
                f"{tuple(mask.shape)} must both be out_size {tuple(out_size)}"
            )
        if not float(interval) > 0:
            raise ValueError(
                f"evaluate_depth_maps: pair {i}: depth_interval must be positive, got {interval}"
            )
        metric.update(
            upsample_depth(pred, out_size)[None],
            gt[None].to(torch.float64),
            mask[None].bool(),
            torch.tensor([float(interval)], dtype=torch.float64),
        )
    out = {k: float(v) for k, v in metric.compute().items()}
    out["n_images"] = int(metric.n_images)
    return out


def score_blendedmvs(
    pred: str | os.PathLike,
    root: str | os.PathLike,
    scenes: str = "validation_list.txt",
    num_depth: int = EVAL_NUM_DEPTH,
) -> dict:
    """Score the ``gcmvs.test`` depth maps ``pred/{scene}/depth_est/*.pfm`` of the scenes listed in
    ``root/scenes`` against the ground truth ``root/{scene}/rendered_depth_maps`` (:func:`evaluate_depth_maps`
    at the ground truth's size; mask ``depth_min < gt < depth_max``, interval ``(max - min) / num_depth``
    of the scene's ``cams/{v:08d}_cam.txt``).

    Returns:
        ``{"scenes", "num_depth", **evaluate_depth_maps(...)}``.

    Raises:
        FileNotFoundError: a list, a scene without predicted depth maps, a missing ground-truth file.
        MVSFormatError: a file that cannot be read, named.
    """
    root, pred = Path(root), Path(pred)
    names = (root / scenes).read_text().split()
    views = []
    for scene in names:
        found = sorted((pred / scene / "depth_est").glob("*.pfm"))
        if not found:
            raise FileNotFoundError(f"{pred / scene / 'depth_est'}: no predicted depth maps of {scene}")
        views += [(scene, path) for path in found]

    def pairs():
        for scene, path in views:
            cam = read_cam(root / scene / "cams" / f"{path.stem}_cam.txt", depth_line="min_max")
            gt = read_depth(root / scene / "rendered_depth_maps" / path.name)
            mask = (gt > cam.depth_min) & (gt < cam.depth_max)
            yield read_depth(path), gt, mask, (cam.depth_max - cam.depth_min) / num_depth

    # predictions are upsampled to the ground truth's size: 576x768 for the real low-res set
    size = read_depth(root / views[0][0] / "rendered_depth_maps" / views[0][1].name).shape
    return {"scenes": names, "num_depth": num_depth, **evaluate_depth_maps(pairs(), out_size=size)}


def write_blendedmvs_scores(scores: dict, out: str | os.PathLike) -> Path:
    """Write :func:`score_blendedmvs`'s record to ``out/blendedmvs_scores.json`` (atomically); returns it."""
    path = Path(out) / SCORES_FILE
    write_json(path, scores)
    return path
