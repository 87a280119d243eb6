"""Torch datasets for the DTU training layout and the BlendedMVS (low-res) layout.

Both return one sample as a dict following the training-batch table of the project conventions, without the
batch dimension (N network views, V = 1 + max(N - 1, M) loaded cameras, M GC source views, D hypotheses,
H x W full input size). Only the N network views' images are decoded: the GC needs the cameras and ground
truth of its M source views, not their images.

==================  ========================  ===============================================================
key                 shape / type              meaning
==================  ========================  ===============================================================
``imgs``            float32 [N, 3, H, W]      RGB / 255 of the network views: reference, first N-1 sources
``intrinsics``      float32 [V, 3, 3]         K at full input resolution (stage 3); view 0 = reference, then
                                              sources in pair order (the first N match ``imgs``)
``extrinsics``      float32 [V, 4, 4]         world -> camera, same views
``depth_values``    float32 [D]               hypotheses of the reference range (first/last span stage 1)
``depth_interval``  float32 []                spacing used to build ``depth_values``
``eval_interval``   float32 []                BlendedMVS only: the evaluation's interval, (max - min) / 128
                                              (Darmon et al.), the unit of the ``val/epe_intervals`` metrics
``depth``           {stage: float32 [h, w]}   reference ground truth, nearest-downsampled
``mask``            {stage: bool [h, w]}      valid reference ground truth
``src_depths``      {stage: float32 [M,h,w]}  ground truth of the M GC source views (0 = invalid)
``view_ids``        int64 [V]                 file ids of the V views
``scan``            str                       scan / scene name
``ref_view``        int                       reference view id
``light``           int                       DTU light index (-1 for BlendedMVS)
==================  ========================  ===============================================================

Stage maps are strided samples of the full-resolution map (``[::4, ::4]`` for stage 1, ``[::2, ::2]`` for
stage 2), which is what ``cv2.resize(..., INTER_NEAREST)`` to 1/4 and 1/2 gives.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from gcmvs.data.errors import MVSFormatError
from gcmvs.data.io import (
    EVAL_NUM_DEPTH,
    Camera,
    check_pair_views,
    read_cam,
    read_depth,
    read_gray,
    read_image,
    read_pair,
)
from gcmvs.geometry import STAGE_SCALES, STAGES

__all__ = [
    "EVAL_NUM_DEPTH",
    "BlendedMVSDataset",
    "DTUTrainDataset",
    "depth_hypotheses",
    "dtu_scan_name",
    "stage_pyramid",
]


PathLike = str | os.PathLike


def depth_hypotheses(depth_min: float, depth_interval: float, num_depth: int) -> np.ndarray:
    """The reference loaders' hypotheses: ``np.arange(min, min + interval * D, interval)`` in float32.

    Float ``arange`` can yield D + 1 values; the extra one is dropped, so the result equals the reference
    whenever the reference has D values.

    Returns:
        float32 ``[D]``.
    """
    values = np.arange(depth_min, depth_min + depth_interval * num_depth, depth_interval, dtype=np.float32)
    return values[:num_depth]


def stage_pyramid(full: np.ndarray) -> dict[str, np.ndarray]:
    """Nearest-downsample ``[..., H, W]`` (H, W divisible by 4) to the three stages.

    Returns:
        ``{"stage1": [..., H/4, W/4], "stage2": [..., H/2, W/2], "stage3": [..., H, W]}``, contiguous copies.
    """
    return {s: np.ascontiguousarray(full[..., ::k, ::k]) for s, k in zip(STAGES, STAGE_SCALES, strict=True)}


def crop_raw_depth(raw: np.ndarray, size: tuple[int, int], path: PathLike = "<array>") -> np.ndarray:
    """DTU ground truth at image geometry: nearest half-resize of a raw map, then its centre (h, w) crop."""
    h, w = size
    half = cv2.resize(raw, (raw.shape[1] // 2, raw.shape[0] // 2), interpolation=cv2.INTER_NEAREST)
    if half.shape[0] < h or half.shape[1] < w:
        raise MVSFormatError.at(
            path,
            f"{raw.shape[1]}x{raw.shape[0]} map is too small: halved to "
            f"{half.shape[1]}x{half.shape[0]} it cannot be cropped to the "
            f"{w}x{h} images (expected 1600x1200 for 640x512)",
        )
    top, left = (half.shape[0] - h) // 2, (half.shape[1] - w) // 2
    return half[top : top + h, left : left + w]


def dtu_scan_name(scan: int | str) -> str:
    """DTU scan folder name: ``1``, ``"1"`` and ``"scan1"`` all give ``"scan1"``."""
    return str(scan) if str(scan).startswith("scan") else f"scan{int(scan)}"


def _view_ids_in(folder: Path, pattern: str) -> set[int]:
    """Integer group 1 of the file names in ``folder`` that fully match ``pattern``."""
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: image folder not found")
    regex = re.compile(pattern)
    return {int(m.group(1)) for name in os.listdir(folder) if (m := regex.fullmatch(name))}


def _check_image_sizes(paths: Sequence[Path], images: Sequence[np.ndarray]) -> tuple[int, int]:
    """All images of a sample must share the reference size, divisible by 4 (stage 1 is at 1/4)."""
    h, w = images[0].shape[:2]
    if h % 4 or w % 4:
        raise MVSFormatError.at(paths[0], f"image is {w}x{h}; width and height must be divisible by 4")
    for path, image in zip(paths[1:], images[1:], strict=True):
        if image.shape[:2] != (h, w):
            raise MVSFormatError.at(
                path,
                f"image is {image.shape[1]}x{image.shape[0]}, the reference view {paths[0].name} is {w}x{h}",
            )
    return h, w


def _sample(
    images: Sequence[np.ndarray],
    cameras: Sequence[Camera],
    k_scale: float,
    depth_values: np.ndarray,
    depth_interval: float,
    depth: np.ndarray,
    mask: np.ndarray,
    src_depths: np.ndarray,
) -> dict:
    """The tensors of one sample (module docstring); ``k_scale`` takes the file's K to full resolution."""
    intrinsics = np.stack([c.intrinsic for c in cameras])
    intrinsics[:, :2] *= k_scale
    imgs = np.ascontiguousarray(np.stack(images).transpose(0, 3, 1, 2))
    return {
        "imgs": torch.from_numpy(imgs).float().div_(255.0),
        "intrinsics": torch.from_numpy(intrinsics.astype(np.float32)),
        "extrinsics": torch.from_numpy(np.stack([c.extrinsic for c in cameras]).astype(np.float32)),
        "depth_values": torch.from_numpy(depth_values),
        "depth_interval": torch.tensor(depth_interval, dtype=torch.float32),
        "depth": {s: torch.from_numpy(d) for s, d in stage_pyramid(depth).items()},
        "mask": {s: torch.from_numpy(m) for s, m in stage_pyramid(mask).items()},
        "src_depths": {s: torch.from_numpy(d) for s, d in stage_pyramid(src_depths).items()},
    }


def crop_window(mask: np.ndarray, size: tuple[int, int], step: int = 4) -> tuple[int, int]:
    """Top-left corner ``(y0, x0)`` of a random ``size`` window of ``mask``'s frame around one valid pixel.

    The pixel is drawn uniformly among the ``True`` ones of ``mask`` [H, W] with torch's global generator
    (seeded per DataLoader worker), so every window holds ground truth. Both corner coordinates are multiples
    of ``step`` (the coarsest stage's stride), so that cropping the stage maps equals striding the crop.
    ``size`` must fit in the frame and ``H - h``, ``W - w`` be multiples of ``step``.
    """
    valid = np.flatnonzero(mask)
    pick = int(valid[torch.randint(len(valid), ()).item()])
    corner = []
    for centre, extent, full in zip(divmod(pick, mask.shape[1]), size, mask.shape, strict=True):
        # corners c with c <= centre < c + extent, 0 <= c <= full - extent, c % step == 0
        lo = -(-max(0, centre - extent + 1) // step)
        hi = min(centre, full - extent) // step
        corner.append(step * int(torch.randint(lo, hi + 1, ()).item()))
    return corner[0], corner[1]


class DTUTrainDataset(Dataset):
    """DTU training/validation samples from the MVSNet-preprocessed training set.

    Layout under ``root`` (s = image width / 640; s = 1 for the real data)::

        Cameras/pair.txt                               one view selection shared by every scan
        Cameras/train/{v:08d}_cam.txt                  K at 1/4 of the image size, depth line 'min interval'
        Rectified/scan{n}_train/rect_{v+1:03d}_{l}_r5000.png   640s x 512s RGB
        Depths_raw/scan{n}/depth_map_{v:04d}.pfm       1600s x 1200s ground truth
        Depths_raw/scan{n}/depth_visual_{v:04d}.png    same size; valid where the value is > 10

    Ground truth (reference and the M GC source views) is nearest-resized to half size, centre-cropped to the
    image size (offsets ``((raw_h/2 - H)/2, (raw_w/2 - W)/2)``: 44 and 80 at s = 1) and strided to the stages.
    One sample per (scan, reference view, light); references with fewer than
    ``max(num_views_net - 1, num_gc_views)`` sources are skipped. V = 1 + that number cameras are returned:
    the network's sources are the first ``num_views_net - 1`` of them (the only images read), the GC views
    the first ``num_gc_views``.

    With ``crop = (h, w)`` every view of a sample (images, K, reference and GC ground truth) is cut to the
    same random h x w window (:func:`crop_window`: one that holds a valid reference pixel, corner on the
    stage-1 grid): a smaller camera with the same poses, so each step costs less (short CPU runs such as the
    demo train more steps in the same time). ``None`` (the reference) keeps the full image.

    Args:
        root: the training-set folder.
        split_scans: scans as numbers (``1``) or names (``"scan1"`` or ``"1"``).
        num_views_net: N, views the network uses (reference + first N-1 sources).
        num_gc_views: M, source views whose ground truth is loaded for the GC penalty.
        lights: light indices; each is a separate sample.
        interval_scale: multiplies the file's depth interval.
        num_depth: D, number of hypotheses.
        crop: ``(h, w)`` random window of every sample, multiples of 32 within the image; ``None``: none.
    """

    def __init__(
        self,
        root: PathLike,
        split_scans: Sequence[int] | Sequence[str],
        num_views_net: int = 3,
        num_gc_views: int = 8,
        lights: Iterable[int] = range(7),
        interval_scale: float = 1.06,
        num_depth: int = 192,
        crop: tuple[int, int] | None = None,
    ) -> None:
        if crop is not None and (len(crop) != 2 or any(int(c) <= 0 or int(c) % 32 for c in crop)):
            raise ValueError(f"crop must be (height, width), positive multiples of 32, got {crop!r}")
        if num_views_net < 1 or num_gc_views < 0:
            raise ValueError(
                f"need num_views_net >= 1 and num_gc_views >= 0, got {num_views_net}, {num_gc_views}"
            )
        self.root = Path(root)
        self.scans = [dtu_scan_name(s) for s in split_scans]
        self.lights = [int(light) for light in lights]
        if not self.scans or not self.lights:
            raise ValueError(
                f"{self.root}: need at least one scan and one light, got {split_scans!r}, {lights!r}"
            )
        self.num_views_net = num_views_net
        self.num_gc_views = num_gc_views
        self.interval_scale = interval_scale
        self.num_depth = num_depth
        self.crop = None if crop is None else (int(crop[0]), int(crop[1]))
        num_src = max(num_views_net - 1, num_gc_views)

        pair_path = self.root / "Cameras" / "pair.txt"
        pairs = read_pair(pair_path)
        views = sorted({v for ref, src in pairs.items() for v in (ref, *(s for s, _ in src))})
        # DTU's 49 cameras are shared by every scan: parse (and validate) them once.
        self.cameras = {v: read_cam(self._cam_path(v), depth_line="min_interval") for v in views}
        self.samples: list[tuple[str, int, list[int], int]] = []
        for scan in self.scans:
            folder = self.root / "Rectified" / f"{scan}_train"
            found = [_view_ids_in(folder, rf"rect_(\d+)_{light}_r5000\.png") for light in self.lights]
            # File numbers count from 1; a view needs an image for every requested light.
            existing = {i - 1 for i in set.intersection(*found)}
            check_pair_views(pairs, existing, pair_path, image_dir=f"{folder} (lights {self.lights})")
            self.samples += [
                (scan, ref, [s for s, _ in src[:num_src]], light)
                for ref, src in pairs.items()
                if len(src) >= num_src
                for light in self.lights
            ]
        if not self.samples:
            raise ValueError(
                f"{pair_path}: no reference view has the {num_src} source views needed "
                f"(num_views_net={num_views_net}, num_gc_views={num_gc_views})"
            )

    def _cam_path(self, view: int) -> Path:
        return self.root / "Cameras" / "train" / f"{view:08d}_cam.txt"

    def _depth_path(self, scan: str, view: int) -> Path:
        return self.root / "Depths_raw" / scan / f"depth_map_{view:04d}.pfm"

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict:
        scan, ref, sources, light = self.samples[index]
        view_ids = [ref, *sources]
        folder = self.root / "Rectified" / f"{scan}_train"
        paths = [folder / f"rect_{v + 1:03d}_{light}_r5000.png" for v in view_ids[: self.num_views_net]]
        images = [read_image(p) for p in paths]
        size = _check_image_sizes(paths, images)

        depth_path = self._depth_path(scan, ref)
        raw_depth = read_depth(depth_path)
        visual_path = depth_path.with_name(f"depth_visual_{ref:04d}.png")
        visual = read_gray(visual_path)
        if visual.shape != raw_depth.shape:
            raise MVSFormatError.at(
                visual_path,
                f"mask is {visual.shape[1]}x{visual.shape[0]}, the depth "
                f"map {depth_path.name} is "
                f"{raw_depth.shape[1]}x{raw_depth.shape[0]}",
            )
        depth = crop_raw_depth(raw_depth, size, depth_path)
        mask = crop_raw_depth(visual, size, visual_path) > 10
        if not mask.any():
            raise MVSFormatError.at(
                visual_path, f"reference mask is empty: no pixel > 10 in the {size[1]}x{size[0]} centre crop"
            )
        gc_views = sources[: self.num_gc_views]
        src_depths = np.zeros((len(gc_views), *size), np.float32)
        for i, v in enumerate(gc_views):
            path = self._depth_path(scan, v)
            src_depths[i] = crop_raw_depth(read_depth(path), size, path)

        y0 = x0 = 0
        if self.crop is not None:
            if self.crop[0] > size[0] or self.crop[1] > size[1]:
                crop = f"{self.crop[1]}x{self.crop[0]}"
                raise ValueError(f"{paths[0]}: crop {crop} is larger than the {size[1]}x{size[0]} image")
            y0, x0 = crop_window(mask, self.crop)
            window = np.s_[..., y0 : y0 + self.crop[0], x0 : x0 + self.crop[1]]
            images = [img[y0 : y0 + self.crop[0], x0 : x0 + self.crop[1]] for img in images]
            depth, mask, src_depths = depth[window], mask[window], src_depths[window]

        ref_cam = self.cameras[ref]
        interval = ref_cam.depth_interval * self.interval_scale
        sample = _sample(
            images,
            [self.cameras[v] for v in view_ids],
            4.0,
            depth_hypotheses(ref_cam.depth_min, interval, self.num_depth),
            interval,
            depth,
            mask,
            src_depths,
        )
        # pixel centres sit at integer coordinates: the window moves the principal point by its corner
        sample["intrinsics"][:, 0, 2] -= x0
        sample["intrinsics"][:, 1, 2] -= y0
        sample.update(view_ids=torch.tensor(view_ids), scan=scan, ref_view=ref, light=light)
        return sample


class BlendedMVSDataset(Dataset):
    """BlendedMVS (low-res, 768x576) fine-tuning samples.

    Layout under ``root``, per scene::

        {scene}/blended_images/{v:08d}.jpg
        {scene}/cams/{v:08d}_cam.txt              K at full image size; depth line 'min interval num max'
        {scene}/cams/pair.txt                     (or 'min max')
        {scene}/rendered_depth_maps/{v:08d}.pfm   same size as the image

    V = 1 + max(N - 1, M) cameras are returned: the network's N - 1 sources are the first of them (the only
    images read), the M GC views (whose ground truth is read) the first ``num_gc_views``. The reference
    loader has M = N - 1. The hypotheses span the reference camera's [depth_min, depth_max] with interval
    ``(max - min) / num_depth``; the mask is ``depth_min <= depth <= depth_min + interval * (num_depth - 1)``.
    The metrics' unit is the evaluation's interval (``eval_interval`` = ``(max - min) /``
    :data:`EVAL_NUM_DEPTH`, whatever ``num_depth``).
    References with fewer than V - 1 sources are skipped. The cameras of every used view are read (and
    checked) once, here.

    Args:
        root: the dataset folder.
        list_file: text file with one scene name per line, or the scene names themselves.
        num_views_net: N, views the network uses (reference + first N-1 sources).
        num_gc_views: M, source views whose ground truth is loaded for the GC penalty.
        num_depth: D, number of hypotheses.
    """

    def __init__(
        self,
        root: PathLike,
        list_file: PathLike | Sequence[str],
        num_views_net: int = 7,
        num_gc_views: int = 6,
        num_depth: int = 128,
    ) -> None:
        if num_views_net < 1 or num_gc_views < 0:
            raise ValueError(
                f"need num_views_net >= 1 and num_gc_views >= 0, got {num_views_net}, {num_gc_views}"
            )
        self.root = Path(root)
        if isinstance(list_file, str | os.PathLike):
            self.scenes = Path(list_file).read_text().split()
            if not self.scenes:
                raise MVSFormatError.at(list_file, "no scene names in the list file")
        else:
            self.scenes = list(list_file)
        self.num_views_net = num_views_net
        self.num_gc_views = num_gc_views
        self.num_depth = num_depth
        num_src = max(num_views_net - 1, num_gc_views)
        self.samples: list[tuple[str, int, list[int]]] = []
        self.cameras: dict[tuple[str, int], Camera] = {}
        for scene in self.scenes:
            pair_path = self.root / scene / "cams" / "pair.txt"
            pairs = read_pair(pair_path)
            folder = self.root / scene / "blended_images"
            check_pair_views(pairs, _view_ids_in(folder, r"(\d+)\.jpg"), pair_path, image_dir=folder)
            samples = [
                (scene, ref, [s for s, _ in src[:num_src]])
                for ref, src in pairs.items()
                if len(src) >= num_src
            ]
            for _, ref, sources in samples:
                for v in (ref, *sources):
                    if (scene, v) not in self.cameras:
                        # The reference loader takes the range as the first and last number of the line.
                        self.cameras[scene, v] = read_cam(self._cam_path(scene, v), depth_line="min_max")
                if self.cameras[scene, ref].depth_max is None:
                    raise MVSFormatError.at(
                        self._cam_path(scene, ref),
                        "BlendedMVS camera needs depth_max: "
                        "the depth line must be 'min interval num max' or 'min max'",
                    )
            self.samples += samples
        if not self.samples:
            raise ValueError(
                f"{self.root}: no reference view of scenes {self.scenes} has the {num_src} "
                f"source views needed (num_views_net={num_views_net}, "
                f"num_gc_views={num_gc_views})"
            )

    def _cam_path(self, scene: str, view: int) -> Path:
        return self.root / scene / "cams" / f"{view:08d}_cam.txt"

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict:
        scene, ref, sources = self.samples[index]
        view_ids = [ref, *sources]
        folder = self.root / scene
        paths = [folder / "blended_images" / f"{v:08d}.jpg" for v in view_ids]
        images = [read_image(p) for p in paths[: self.num_views_net]]
        size = _check_image_sizes(paths[: self.num_views_net], images)
        cameras = [self.cameras[scene, v] for v in view_ids]
        ref_cam = cameras[0]

        gt_views = view_ids[: 1 + self.num_gc_views]
        depths = np.zeros((len(gt_views), *size), np.float32)
        for i, v in enumerate(gt_views):
            path = folder / "rendered_depth_maps" / f"{v:08d}.pfm"
            depth = read_depth(path)
            if depth.shape != size:
                image = paths[i] if i < len(images) else paths[0]
                raise MVSFormatError.at(
                    path,
                    f"depth map is {depth.shape[1]}x{depth.shape[0]}, the image "
                    f"{image.name} is {size[1]}x{size[0]}",
                )
            depths[i] = depth
        interval = (ref_cam.depth_max - ref_cam.depth_min) / self.num_depth
        depth = depths[0]
        mask = (depth >= ref_cam.depth_min) & (depth <= ref_cam.depth_min + interval * (self.num_depth - 1))
        if not mask.any():
            raise MVSFormatError.at(
                folder / "rendered_depth_maps" / f"{ref:08d}.pfm",
                f"reference mask is empty: no depth in [{ref_cam.depth_min:g}, "
                f"{ref_cam.depth_max:g}] (range of {ref_cam.path})",
            )
        sample = _sample(
            images,
            cameras,
            1.0,
            depth_hypotheses(ref_cam.depth_min, interval, self.num_depth),
            interval,
            depth,
            mask,
            depths[1:],
        )
        eval_interval = (ref_cam.depth_max - ref_cam.depth_min) / EVAL_NUM_DEPTH
        sample.update(
            view_ids=torch.tensor(view_ids),
            scan=scene,
            ref_view=ref,
            light=-1,
            eval_interval=torch.tensor(eval_interval, dtype=torch.float32),
        )
        return sample
