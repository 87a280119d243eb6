"""Inference as a library: a checkpoint's network, test-time cascade settings, and the depth maps of every
reference view of a test set — what ``python -m gcmvs.test``, the point-cloud callback
(:mod:`gcmvs.lit.pointcloud`), the experiments job and the demo run.

For every reference view of every scene :func:`infer_views` writes, under ``out/{scene}/`` (what fusion
reads)::

    depth_est/{v:08d}.pfm     stage-3 depth at network-input resolution (+ .png preview, one scale per scene)
    confidence/{v:08d}.pfm    conf_3 · up(conf_1) · up(conf_2): the product of the stages' confidences,
                              stages 1-2 upsampled bilinearly (as the reference) (+ .png preview)
    cams/{v:08d}_cam.txt      K at that resolution, the extrinsic, the hypotheses' range
    images/{v:08d}.jpg        the network-input image
    pair.txt                  the scene's view selection

Views already written are skipped unless ``overwrite``; every file is written atomically, the camera last.
No Lightning here: a checkpoint is read by :mod:`gcmvs.models.checkpoint`.
"""

from __future__ import annotations

import logging
import os
from collections import deque
from collections.abc import Hashable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from gcmvs.config import ConfigError

if TYPE_CHECKING:
    import torch
    from torch import nn

    from gcmvs.data.testsets import MVSTestDataset

__all__ = [
    "OUTPUTS",
    "PyramidCache",
    "autocast_dtype",
    "confidence_product",
    "infer_checkpoint",
    "infer_views",
    "inference_model",
    "resolve_device",
    "reuse_order",
]

log = logging.getLogger("gcmvs.inference")
OUTPUTS = ("depth_est/{v:08d}.pfm", "confidence/{v:08d}.pfm", "cams/{v:08d}_cam.txt", "images/{v:08d}.jpg")


def _done(folder: Path, view: int) -> bool:
    return all((folder / name.format(v=view)).is_file() for name in OUTPUTS)


def _colour(values, lo: float, hi: float, cmap: str):
    """uint8 RGB preview of ``values`` on the fixed scale [lo, hi]."""
    import numpy as np
    from matplotlib import colormaps

    scaled = np.clip((values - lo) / max(hi - lo, 1e-12), 0, 1)
    return (colormaps[cmap](scaled)[..., :3] * 255).astype(np.uint8)


def confidence_product(outputs: dict) -> torch.Tensor:
    """``[B, H, W]``: stage-3 confidence times the bilinearly upsampled stage-1 and stage-2 confidences."""
    import torch.nn.functional as F

    last = outputs["stage3"]["confidence"]
    conf = last.float()
    for stage in ("stage1", "stage2"):
        c = outputs[stage]["confidence"].float()[:, None]
        conf = conf * F.interpolate(c, size=last.shape[-2:], mode="bilinear", align_corners=False)[:, 0]
    return conf


def inference_model(
    model: nn.Module,
    ndepths: Sequence[int] | None = None,
    depth_interval_ratios: Sequence[float] | None = None,
) -> nn.Module:
    """A new network of ``model``'s class with the test-time cascade settings and the same weights.

    Args:
        model: a gcmvs network (its ``hparams`` rebuild it).
        ndepths, depth_interval_ratios: planes and interval ratios per stage; ``None`` keeps ``model``'s.

    Returns:
        the new network, on the CPU, in training mode (move it and call ``eval()``).
    """
    import torch

    cascade = {
        k: list(v)
        for k, v in (("ndepths", ndepths), ("depth_interval_ratios", depth_interval_ratios))
        if v is not None
    }
    # ordinary parameters even when called under inference mode (a Lightning validation hook): inference
    # tensors could not be updated in place outside it
    with torch.inference_mode(False):
        copy = type(model)(**{**model.hparams, **cascade})
        copy.load_state_dict(model.state_dict())
    return copy


def autocast_dtype(precision: str | int) -> torch.dtype | None:
    """The autocast dtype of ``precision`` ``32`` (none), ``bf16`` or ``16``."""
    import torch

    dtype = {"32": None, "bf16": torch.bfloat16, "16": torch.float16}.get(str(precision), "bad")
    if dtype == "bad":
        raise ConfigError(f"precision={precision}: expected 32, bf16 or 16")
    return dtype


def reuse_order(
    samples: Sequence[tuple[str, int, Sequence[int]]], indices: Sequence[int], recent: int = 3
) -> list[int]:
    """``indices`` of ``samples`` (scene, reference view, source views) reordered, scene by scene, so that
    each window (the reference and its sources) shares as many images as it can with the last ``recent``
    windows: what they share is still in the :class:`PyramidCache` (a synthetic 49-view DTU-layout scan:
    1.04 pyramids computed per view with 18 kept, instead of the 5 of a window; ties keep the given order)."""
    windows = {i: {samples[i][1], *samples[i][2]} for i in indices}
    by_scene: dict[str, list[int]] = {}
    for i in indices:
        by_scene.setdefault(samples[i][0], []).append(i)
    order = []
    for left in by_scene.values():
        done = [left.pop(0)]
        while left:
            near = set().union(*(windows[i] for i in done[-recent:]))
            best = max(range(len(left)), key=lambda j: (len(windows[left[j]] & near), -j))
            done.append(left.pop(best))
        order += done
    return order


def _nbytes(pyramid: dict[str, torch.Tensor]) -> int:
    return sum(t.numel() * t.element_size() for t in pyramid.values())


class PyramidCache:
    """The feature network's outputs of single images (``model.pyramids``), computed once per image and kept
    while they will be asked for again, within ``max_bytes``; when that is full, the pyramid asked for last
    goes (Belady's rule: the fewest recomputations for the known order of requests).

    A view is a source of several reference views (on DTU each of the 49 is in about 5 windows); in eval
    mode an image's pyramid does not depend on the batch it comes in, so reusing it changes no output and
    saves the network's costliest part (the full-resolution deformable layers) on most images.

    Args:
        model: a gcmvs network in eval mode.
        plan: the keys (one per image, e.g. ``(scene, view)``) in the order they will be asked for.
        max_bytes: the most the kept pyramids may hold (0: none is kept).
    """

    def __init__(self, model: nn.Module, plan: Sequence[Hashable], max_bytes: int):
        self.model, self.max_bytes = model, max_bytes
        self._uses: dict[Hashable, deque[int]] = {}
        for time, key in enumerate(plan):
            self._uses.setdefault(key, deque()).append(time)
        self._kept: dict[Hashable, dict[str, torch.Tensor]] = {}
        self._time = self.bytes = self.computed = self.reused = 0

    def __call__(
        self, imgs: torch.Tensor, keys: Sequence[Sequence[Hashable]]
    ) -> list[dict[str, torch.Tensor]]:
        """The N per-view pyramids of ``imgs`` [B, N, 3, H, W] (dicts of [B, C, h, w], as
        ``model.pyramids``); ``keys[b][i]`` names image ``(b, i)``, the next B·N keys of the plan."""
        import torch

        if len(keys) != imgs.shape[0] or any(len(row) != imgs.shape[1] for row in keys):
            raise ValueError(f"PyramidCache: {tuple(imgs.shape[:2])} images but keys of {len(keys)} rows")
        rows = [
            [self._pyramid(key, image) for key, image in zip(row, views, strict=True)]
            for row, views in zip(keys, imgs, strict=True)
        ]
        return [{k: torch.cat([row[i][k] for row in rows]) for k in rows[0][i]} for i in range(imgs.shape[1])]

    def _pyramid(self, key: Hashable, image: torch.Tensor) -> dict[str, torch.Tensor]:
        uses = self._uses.get(key)
        if not uses or uses[0] != self._time:
            raise RuntimeError(
                f"PyramidCache: request {self._time} is {key!r}, which the plan does not have there"
            )
        uses.popleft()
        self._time += 1
        if key in self._kept:
            self.reused += 1
            pyramid = self._kept[key] if uses else self._kept.pop(key)
            self.bytes -= 0 if uses else _nbytes(pyramid)
            return pyramid
        pyramid = self.model.pyramids(image[None, None])[0]
        self.computed += 1
        if uses:
            self._kept[key] = pyramid
            self.bytes += _nbytes(pyramid)
            while self.bytes > self.max_bytes:
                self.bytes -= _nbytes(self._kept.pop(max(self._kept, key=lambda k: self._uses[k][0])))
        return pyramid


def _depth_ranges(dataset: MVSTestDataset) -> dict[str, tuple[float, float]]:
    """Per scene ``(lo, hi)``: one depth colour scale for the scene's previews."""
    ranges = {}
    for scene, cams in dataset.cameras.items():
        lo = min(c.depth_min for c in cams.values())
        hi = max(
            c.depth_max or c.depth_min + c.depth_interval * (c.depth_num or dataset.num_depth)
            for c in cams.values()
        )
        ranges[scene] = (lo, hi)
    return ranges


def infer_views(
    model: nn.Module,
    dataset: MVSTestDataset,
    out: str | os.PathLike,
    device: torch.device,
    dtype: torch.dtype | None = None,
    batch_size: int = 1,
    num_workers: int = 0,
    overwrite: bool = False,
    progress: bool = True,
    feature_cache_mb: float = 1024,
) -> int:
    """Infer every reference view of ``dataset`` and write the per-view outputs (module docstring).

    Args:
        model: the network, already on ``device`` and in eval mode (e.g. :func:`inference_model`).
        dataset: the test scenes.
        out: output folder; each scene goes to ``out / scene``.
        device: where the network runs.
        dtype: autocast dtype (:func:`autocast_dtype`); ``None``: float32.
        batch_size, num_workers: of the DataLoader over the views to infer.
        overwrite: infer views that are already written too.
        progress: show a progress bar.
        feature_cache_mb: memory for images' feature pyramids kept for the later reference views they
            serve (:class:`PyramidCache`; at 864x1152 one image's is 56 MB); 0 recomputes every one.

    Returns:
        the number of views inferred.
    """
    import numpy as np
    import torch
    from tqdm import tqdm

    from gcmvs.atomic import atomic_write
    from gcmvs.data.io import Camera, write_cam, write_image, write_pfm

    out = Path(out)
    todo = [
        i for i, (scene, ref, _) in enumerate(dataset.samples) if overwrite or not _done(out / scene, ref)
    ]
    todo = reuse_order(dataset.samples, todo)
    log.info(
        "%d of %d views to infer (%d already written) into %s",
        len(todo),
        len(dataset.samples),
        len(dataset.samples) - len(todo),
        out,
    )
    for scene in dataset.scenes:  # the scene's view selection (atomic: a kill never leaves half of it)
        atomic_write(out / scene / "pair.txt", (dataset.root / scene / dataset.pair_file).read_bytes())
    ranges = _depth_ranges(dataset)

    # its own generator: iterating draws a seed, which must not come from (and shift) a training run's RNG
    loader = torch.utils.data.DataLoader(
        torch.utils.data.Subset(dataset, todo),
        batch_size=batch_size,
        num_workers=num_workers,
        shuffle=False,
        generator=torch.Generator(),
    )
    plan = [(dataset.samples[i][0], v) for i in todo for v in (dataset.samples[i][1], *dataset.samples[i][2])]
    cache = PyramidCache(model, plan, int(feature_cache_mb * 2**20))
    with torch.no_grad(), tqdm(total=len(todo), desc="inference", unit="view", disable=not progress) as bar:
        for batch in loader:
            tensors = {k: v.to(device) for k, v in batch.items() if isinstance(v, torch.Tensor)}
            keys = [
                [(s, v) for v in ids]
                for s, ids in zip(batch["scan"], batch["view_ids"].tolist(), strict=True)
            ]
            with torch.autocast(device.type, dtype=dtype, enabled=dtype is not None):
                outputs = model(tensors, cache(tensors["imgs"], keys))
            depth = outputs["stage3"]["depth"].float().cpu().numpy()
            conf = confidence_product(outputs).cpu().numpy()
            for b, (scene, ref) in enumerate(zip(batch["scan"], batch["ref_view"].tolist(), strict=True)):
                folder = out / scene
                image = (batch["imgs"][b, 0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
                values = tensors["depth_values"][b].double().cpu().numpy()
                file_cam = dataset.cameras[scene][ref]  # float64, as read: K scaled to the output size
                (height, width), (h, w) = batch["original_size"][b].tolist(), depth[b].shape
                k = file_cam.intrinsic * np.array([[w / width], [h / height], [1.0]])
                cam = Camera(
                    file_cam.extrinsic,
                    k,
                    depth_min=float(values[0]),
                    depth_interval=float(values[1] - values[0]),
                    depth_num=len(values),
                    depth_max=float(values[-1]),
                )
                write_pfm(folder / "depth_est" / f"{ref:08d}.pfm", depth[b])
                write_pfm(folder / "confidence" / f"{ref:08d}.pfm", conf[b])
                preview = _colour(depth[b], *ranges[scene], "viridis")
                write_image(folder / "depth_est" / f"{ref:08d}.png", preview)
                write_image(folder / "confidence" / f"{ref:08d}.png", _colour(conf[b], 0, 1, "magma"))
                write_image(folder / "images" / f"{ref:08d}.jpg", image)
                write_cam(folder / "cams" / f"{ref:08d}_cam.txt", cam)  # last: marks the view as done
                bar.update()
            del outputs  # not alive during the next forward pass (~0.15 GiB at 864x1152)
    if todo:
        log.info("feature pyramids: %d computed, %d reused", cache.computed, cache.reused)
    return len(todo)


def resolve_device(name: str) -> torch.device:
    """``auto`` (CUDA when available, else the CPU) or a torch device name (``cpu``, ``cuda:1``, ...)."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def infer_checkpoint(
    ckpt: str | os.PathLike,
    dataset: MVSTestDataset,
    out: str | os.PathLike,
    cascade: dict | None = None,
    device: str = "auto",
    precision: str | int = 32,
    batch_size: int = 1,
    num_workers: int = 0,
    overwrite: bool = False,
    progress: bool = True,
    feature_cache_mb: float = 1024,
) -> int:
    """The network of the checkpoint ``ckpt`` (any format :func:`gcmvs.models.checkpoint.load_model` reads)
    with the test-time ``cascade`` settings (``ndepths``, ``depth_interval_ratios``; missing or None: the
    checkpoint's), then :func:`infer_views` into ``out`` on ``device`` (:func:`resolve_device`) under the
    autocast of ``precision`` (:func:`autocast_dtype`); ``feature_cache_mb`` as :func:`infer_views`.

    Returns:
        the number of views inferred.
    """
    from gcmvs.models.checkpoint import load_model

    dtype = autocast_dtype(precision)  # a bad precision fails before the checkpoint is read
    target = resolve_device(device)
    model = inference_model(load_model(ckpt), **(cascade or {})).to(target).eval()
    return infer_views(
        model, dataset, out, target, dtype, batch_size, num_workers, overwrite, progress, feature_cache_mb
    )
