"""Test-time scenes in the MVSNet layout: DTU test, Tanks and Temples, custom (e.g. COLMAP-converted) scenes.

Layout of one scene folder (``root / scene``)::

    {image_dir}/{v:08d}.jpg       DTU test: images_post/ if present, else images/
    {cam_dir}/{v:08d}_cam.txt     K at the image's own resolution (DTU: cams/, Tanks and Temples: cams_1/)
    {pair_file}                   pair.txt (BlendedMVS: cams/pair.txt); view ids need not be contiguous

One sample per reference view of ``pair.txt``: the reference and its first N−1 sources (a reference with fewer
sources repeats its first one, as the reference loader does), every image resized to the network input size of
the reference image (:func:`mvs_input_size`, bilinear) and its K scaled by the same factors. Depth hypotheses
follow one of the reference loaders' rules (:func:`inference_hypotheses`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from gcmvs.data.datasets import depth_hypotheses
from gcmvs.data.errors import DatasetLayoutError, MVSFormatError
from gcmvs.data.io import Camera, read_cam, read_image, read_pair

__all__ = ["MVSTestDataset", "inference_hypotheses", "mvs_input_size", "synthetic_test_set"]

PathLike = str | os.PathLike


def mvs_input_size(
    height: int, width: int, max_size: Sequence[int] | None, base: int = 32
) -> tuple[int, int]:
    """The reference's ``scale_mvs_input`` rule: the network input ``(h, w)`` of a ``height × width`` image.

    Larger than ``max_size = (max_h, max_w)``: scaled by ``max_h / height`` (or ``max_w / width`` when that
    still leaves it too wide), then each side floored to a multiple of ``base``; otherwise only floored.
    ``max_size=None`` keeps the native size (floored), e.g. Tanks and Temples 1920×1080 -> 1920×1056.
    """
    scale = 1.0
    if max_size is not None:
        max_h, max_w = max_size
        if height > max_h or width > max_w:
            scale = max_h / height
            if scale * width > max_w:
                scale = max_w / width
    new_h, new_w = math.floor(scale * height / base) * base, math.floor(scale * width / base) * base
    if new_h < base or new_w < base:
        raise ValueError(f"a {width}x{height} image scaled to {max_size} leaves less than {base} pixels")
    return new_h, new_w


def inference_hypotheses(camera: Camera, num_depth: int, interval_scale: float, rule: str) -> np.ndarray:
    """Depth hypotheses ``[D]`` float32 of a reference camera, by the reference loaders' rules.

    ``"dtu"`` (DTU test, ``general_eval``): interval from the file; with a ``num`` on the depth line,
    ``max = min + num · interval`` and ``interval = (max − min) / D``; times ``interval_scale``; D values from
    ``min``. ``"tnt"`` (``tnt_eval``, ``min max`` lines): ``interval = (max − min) / D``, no scale.
    ``"auto"``: ``tnt`` for a camera without an interval (a ``min max`` line), else ``dtu``.
    """
    if rule == "auto":
        rule = "tnt" if camera.depth_interval is None else "dtu"
    if rule == "tnt":
        if camera.depth_max is None:
            raise MVSFormatError.at(
                camera.path or "<camera>", "needs a 'min max' depth line for the tnt rule"
            )
        interval = (camera.depth_max - camera.depth_min) / num_depth
    elif rule == "dtu":
        if camera.depth_interval is None:
            raise MVSFormatError.at(
                camera.path or "<camera>", "needs 'min interval [num [max]]' for the dtu rule"
            )
        interval = camera.depth_interval
        if camera.depth_num is not None:
            interval = camera.depth_num * interval / num_depth
        interval *= interval_scale
    else:
        raise ValueError(f"unknown depth-range rule {rule!r}; expected 'dtu', 'tnt' or 'auto'")
    if not interval > 0:
        raise MVSFormatError.at(camera.path or "<camera>", f"depth range gives interval {interval:g} <= 0")
    return depth_hypotheses(camera.depth_min, interval, num_depth)


class MVSTestDataset(Dataset):
    """Test samples of the scenes ``root / scene`` (module docstring).

    Args:
        root: dataset folder.
        scenes: scene folder names under ``root`` (e.g. ``scan1``, ``intermediate/Family``), or the name of a
            list file under ``root`` with one scene per line (BlendedMVS ``validation_list.txt``); ``None`` =
            every folder below ``root`` that holds a ``pair_file``.
        num_views: N, reference + sources fed to the network (DTU 5, Tanks and Temples 11).
        num_depth: D, hypotheses of the range.
        interval_scale: multiplies the file interval (``"dtu"`` rule; the reference uses 1.06).
        max_size: ``(max_h, max_w)`` network input limit (DTU 864×1152), ``None`` for native sizes.
        cam_dir: camera folder name in a scene.
        image_dirs: image folder names, the first that exists is used.
        depth_line: how a 2-number depth line is read (``gcmvs.data.io.read_cam``).
        range_rule: ``"dtu"``, ``"tnt"`` or ``"auto"`` (:func:`inference_hypotheses`).
        pair_file: the view selection, relative to a scene folder.
    """

    def __init__(
        self,
        root: PathLike,
        scenes: Sequence[str] | None = None,
        num_views: int = 5,
        num_depth: int = 192,
        interval_scale: float = 1.06,
        max_size: Sequence[int] | None = (864, 1152),
        cam_dir: str = "cams",
        image_dirs: Sequence[str] = ("images_post", "images"),
        depth_line: str = "auto",
        range_rule: str = "dtu",
        pair_file: str = "pair.txt",
    ) -> None:
        if root is None or not Path(root).is_dir():
            raise DatasetLayoutError(
                f"scenes.root={root}: not a folder; expected scenes with "
                f"{image_dirs[0]}/, {cam_dir}/ and {pair_file} (MVSNet test layout)"
            )
        if num_views < 2:
            raise ValueError(f"scenes.num_views must be >= 2, got {num_views}")
        self.root = Path(root)
        self.num_views, self.num_depth, self.interval_scale = num_views, num_depth, interval_scale
        self.max_size = tuple(max_size) if max_size is not None else None
        self.cam_dir, self.depth_line, self.range_rule = cam_dir, depth_line, range_rule
        self.pair_file = pair_file
        if isinstance(scenes, str):
            scenes = (self.root / scenes).read_text().split()
        if scenes is None:
            depth = len(Path(pair_file).parts)  # cams/pair.txt: the scene is two levels up
            found = {p.parents[depth - 1] for p in self.root.rglob(Path(pair_file).name)}
            scenes = sorted(str(f.relative_to(self.root)) for f in found if (f / pair_file).is_file())
            if not scenes:
                raise DatasetLayoutError(f"scenes.root={root}: no scene folder with a {pair_file} below it")
        self.scenes = list(scenes)
        self.image_dir: dict[str, Path] = {}
        self.cameras: dict[str, dict[int, Camera]] = {}
        self.samples: list[tuple[str, int, list[int]]] = []
        for scene in self.scenes:
            folder = self.root / scene
            dirs = [folder / d for d in image_dirs if (folder / d).is_dir()]
            if not dirs or not (folder / pair_file).is_file() or not (folder / cam_dir).is_dir():
                raise DatasetLayoutError(
                    f"scenes.root={root}: scene {scene!r} needs {folder}/{pair_file}, "
                    f"{folder}/{cam_dir}/ and one of {list(image_dirs)} in {folder}"
                )
            self.image_dir[scene] = dirs[0]
            pairs = read_pair(folder / pair_file)
            views = sorted({v for ref, src in pairs.items() for v in (ref, *(s for s, _ in src))})
            for v in views:
                if not self._image_path(scene, v).is_file():
                    raise MVSFormatError.at(
                        folder / pair_file, f"view {v} has no image {self._image_path(scene, v)}"
                    )
            self.cameras[scene] = {
                v: read_cam(folder / cam_dir / f"{v:08d}_cam.txt", depth_line) for v in views
            }
            for ref, src in pairs.items():
                if not src:
                    raise MVSFormatError.at(folder / pair_file, f"reference view {ref} has no source view")
                ids = [s for s, _ in src[: num_views - 1]]
                self.samples.append((scene, ref, ids + [ids[0]] * (num_views - 1 - len(ids))))

    def _image_path(self, scene: str, view: int) -> Path:
        return self.image_dir[scene] / f"{view:08d}.jpg"

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict:
        """``imgs [N, 3, h, w]``, ``intrinsics [N, 3, 3]`` at (h, w), ``extrinsics [N, 4, 4]``,
        ``depth_values [D]``, ``scan``, ``ref_view``, ``view_ids [N]``, ``original_size [2]`` (H, W)."""
        scene, ref, sources = self.samples[index]
        view_ids = [ref, *sources]
        images = [read_image(self._image_path(scene, v)) for v in view_ids]
        height, width = images[0].shape[:2]
        new_h, new_w = mvs_input_size(height, width, self.max_size)
        imgs, intrinsics = [], []
        for v, image in zip(view_ids, images, strict=True):
            k = self.cameras[scene][v].intrinsic.copy()
            k[0] *= new_w / image.shape[1]
            k[1] *= new_h / image.shape[0]
            if image.shape[:2] != (new_h, new_w):
                image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
            imgs.append(image)
            intrinsics.append(k)
        ref_cam = self.cameras[scene][ref]
        return {
            "imgs": torch.from_numpy(np.stack(imgs).transpose(0, 3, 1, 2).copy()).float().div_(255.0),
            "intrinsics": torch.from_numpy(np.stack(intrinsics).astype(np.float32)),
            "extrinsics": torch.from_numpy(
                np.stack([self.cameras[scene][v].extrinsic for v in view_ids]).astype(np.float32)
            ),
            "depth_values": torch.from_numpy(
                inference_hypotheses(ref_cam, self.num_depth, self.interval_scale, self.range_rule)
            ),
            "scan": scene,
            "ref_view": ref,
            "view_ids": torch.tensor(view_ids),
            "original_size": torch.tensor([height, width]),
        }


def synthetic_test_set(
    cache_dir: PathLike,
    num_scenes: int = 3,
    views: int = 16,
    height: int = 128,
    width: int = 160,
    generator_seed: int = 0,
    **kwargs,
) -> MVSTestDataset:
    """:class:`MVSTestDataset` on the synthetic DTU-test-layout scans ``scan1..scan{num_scenes}``, generated
    once into ``cache_dir`` (with their evaluation ground truth, ``Points/`` and ``ObsMask/``, in the same
    folder). The generator settings are those of ``data=synthetic``: the same values give the same scenes and
    rigs.

    Args:
        cache_dir, views, height, width, generator_seed: as :class:`SyntheticDTUDataModule`.
        num_scenes: how many scans are generated (``data.scenes`` of ``data=synthetic``).
        **kwargs: the other :class:`MVSTestDataset` arguments (not ``root``; ``scenes``: a list of those
            scans, as in every preset, None for all).
    """
    from gcmvs.data.cache import ensure_synthetic

    root = ensure_synthetic(cache_dir, "dtu_test", num_scenes, views, height, width, generator_seed)
    return MVSTestDataset(root, **kwargs)
