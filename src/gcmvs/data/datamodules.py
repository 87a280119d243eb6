"""LightningDataModules: DTU training / validation, BlendedMVS fine-tuning, and synthetic stand-ins for both.

Every DataModule validates its arguments and its folder layout in the constructor, so that a bad
configuration fails before training starts (:class:`~gcmvs.data.errors.DatasetLayoutError` naming the config
key, the path and what was expected); the datasets themselves (which parse and check every camera and pair
file, raising :class:`~gcmvs.data.errors.MVSFormatError`) are built in :meth:`MVSDataModule.setup`.

Sampling is done here, not by the Trainer (run it with ``use_distributed_sampler=False``): training uses a
:class:`~gcmvs.data.sampling.ResumableDataLoader` over a shuffled, rank-sharded
:class:`~gcmvs.data.sampling.ShardedSampler` (equal lengths on every rank, resumable mid-epoch), validation a
plain DataLoader over an unshuffled, unpadded shard (no sample counted twice).

``batch_size`` is **per device**: under DDP the effective batch is ``batch_size × devices × nodes``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_info
from torch.utils.data import DataLoader, Dataset

from gcmvs.data.cache import ensure_synthetic, synthetic_name
from gcmvs.data.datasets import BlendedMVSDataset, DTUTrainDataset, dtu_scan_name
from gcmvs.data.errors import DatasetLayoutError
from gcmvs.data.sampling import ResumableDataLoader, ShardedSampler, seed_worker
from gcmvs.data.synthetic import dtu_crop
from gcmvs.data.synthetic.layouts import NUM_NEIGHBOURS, check_style

__all__ = [
    "BlendedMVSDataModule",
    "DTUDataModule",
    "MVSDataModule",
    "SyntheticBlendedMVSDataModule",
    "SyntheticDTUDataModule",
]

PathLike = str | os.PathLike

DTU_EXPECTED = (
    "the MVSNet-preprocessed DTU training set (dtu_training): a folder holding Cameras/pair.txt, "
    "Cameras/train/, Rectified/ and Depths_raw/"
)
DTU_HINT = (
    "Set data.root to that folder; or make a synthetic one with `python -m gcmvs.data.synthetic "
    "--format dtu --out DIR` and set data.root=DIR (or run with data=synthetic)."
)
BLENDED_EXPECTED = (
    "the BlendedMVS low-res set: per scene {scene}/blended_images/, {scene}/cams/ (with "
    "pair.txt) and {scene}/rendered_depth_maps/, and the list files (data.train_list, "
    "data.val_list; relative paths are taken under data.root) naming the scenes"
)
BLENDED_HINT = (
    "Set data.root to that folder; or make a synthetic one with `python -m gcmvs.data.synthetic "
    "--format blendedmvs --out DIR` and set data.root=DIR (or run with "
    "data=synthetic_blendedmvs)."
)
VAL_VIEWS = ("all", "net")


# --- argument checks: one message naming the config key
def _int(key: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"data.{key} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _positive(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise ValueError(f"data.{key} must be a number > 0, got {value!r}")
    return float(value)


def _choice(key: str, value: Any, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ValueError(f"data.{key} must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def _optional_bool(key: str, value: Any) -> bool | None:
    if value is not None and not isinstance(value, bool):
        raise ValueError(f"data.{key} must be true, false or null, got {value!r}")
    return value


def _list(key: str, values: Any) -> list:
    if isinstance(values, str | bytes) or not isinstance(values, Iterable):
        raise ValueError(f"data.{key} must be a list, got {values!r}")
    values = list(values)
    if not values:
        raise ValueError(f"data.{key} must not be empty")
    return values


def _scans(key: str, scans: Any) -> list[str]:
    names = []
    for scan in _list(key, scans):
        try:
            names.append(dtu_scan_name(scan))
        except (TypeError, ValueError):
            raise ValueError(
                f"data.{key}: {scan!r} is not a DTU scan (a number such as 1, or 'scan1')"
            ) from None
    if len(set(names)) != len(names):
        raise ValueError(f"data.{key} lists a scan more than once: {names}")
    return names


def _lights(key: str, lights: Any) -> list[int]:
    lights = [_int(key, light, 0) for light in _list(key, lights)]
    if len(set(lights)) != len(lights):
        raise ValueError(f"data.{key} lists a light more than once: {lights}")
    return lights


def _crop(key: str, crop: Any) -> tuple[int, int] | None:
    if crop is None:
        return None
    size = _list(key, crop)
    if len(size) != 2 or any(_int(key, c, 32) % 32 for c in size):
        raise ValueError(f"data.{key} must be null or [height, width], multiples of 32, got {crop!r}")
    return int(size[0]), int(size[1])


def _root(root: Any, expected: str, hint: str) -> Path:
    if root is None or (isinstance(root, str) and root.strip() in ("", "???")):
        raise DatasetLayoutError.at("data.root", "not set", expected, hint)
    return Path(root).expanduser()


def _check_root_folder(root: Path, expected: str, hint: str) -> None:
    if not root.is_dir():
        problem = "not a folder" if root.exists() else "no such folder"
        raise DatasetLayoutError.at("data.root", problem, expected, hint, value=root)


def _stream_seed(*entropy: int) -> int:
    """A 63-bit seed derived from ``entropy`` (data seed, rank, stream): distinct streams never collide."""
    return int(np.random.SeedSequence(list(entropy)).generate_state(1, np.uint64)[0]) >> 1


class MVSDataModule(L.LightningDataModule):
    """Shared logic: argument checks, datasets built in :meth:`setup`, sharded and resumable loaders.

    Subclasses set :attr:`metrics` and implement ``_check_layout()`` and ``_dataset(split)``.

    Args:
        num_views_net: N, views the network sees in training (reference + first N-1 sources in pair order).
        num_gc_views: M, source views whose ground truth and cameras are loaded for the GC penalty.
        val_views: ``"all"``: validation feeds the network all V = 1 + max(N-1, M) loaded views (the
            reference's DTU validation); ``"net"``: the training N.
        batch_size: training batch **per device**; under DDP the effective batch is
            ``batch_size × devices × nodes``.
        val_batch_size: validation batch per device; ``None`` = ``batch_size``.
        num_workers: DataLoader worker processes per device (per loader).
        pin_memory: ``None`` = pin when CUDA is available.
        persistent_workers: keep workers alive between epochs (ignored with ``num_workers=0``).
        seed: data-order seed: epoch e's permutation is a function of (seed, e) only.

    Attributes:
        metrics: ``"dtu"`` or ``"blendedmvs"``, the metric set the training module should log.
        train_dataset, val_dataset: built by :meth:`setup` (``None`` before).
    """

    metrics: ClassVar[str] = ""
    _check_on_init: ClassVar[bool] = True  # synthetic subclasses check after generating, in setup()

    def __init__(
        self,
        *,
        num_views_net: int,
        num_gc_views: int,
        val_views: str,
        batch_size: int = 1,
        val_batch_size: int | None = None,
        num_workers: int = 4,
        pin_memory: bool | None = None,
        persistent_workers: bool = True,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.num_views_net = _int("num_views_net", num_views_net, 2)
        self.num_gc_views = _int("num_gc_views", num_gc_views, 0)
        self.val_views = _choice("val_views", val_views, VAL_VIEWS)
        self.batch_size = _int("batch_size", batch_size, 1)
        self.val_batch_size = (
            self.batch_size if val_batch_size is None else _int("val_batch_size", val_batch_size, 1)
        )
        self.num_workers = _int("num_workers", num_workers, 0)
        self.pin_memory = _optional_bool("pin_memory", pin_memory)
        if not isinstance(persistent_workers, bool):
            raise ValueError(f"data.persistent_workers must be true or false, got {persistent_workers!r}")
        self.persistent_workers = persistent_workers
        self.seed = _int("seed", seed, 0)
        self.train_dataset: Dataset | None = None
        self.val_dataset: Dataset | None = None

    # --- views
    @property
    def num_views(self) -> int:
        """V = 1 + max(N - 1, M): cameras (and, for the first N, images) loaded per training sample."""
        return 1 + max(self.num_views_net - 1, self.num_gc_views)

    @property
    def val_num_views_net(self) -> int:
        """Views the network sees in validation: V for ``val_views="all"``, N for ``"net"``."""
        return self.num_views if self.val_views == "all" else self.num_views_net

    # --- Lightning hooks
    def _ensure_root(self) -> None:
        """Make sure the data folder exists and is checked (real data: done in the constructor)."""

    def _check_layout(self) -> None:
        raise NotImplementedError

    def _dataset(self, split: str) -> Dataset:
        raise NotImplementedError

    def setup(self, stage: str | None = None) -> None:
        """Build the datasets of ``stage`` (``"fit"``: train + val, ``"validate"``: val; ``None``: both)."""
        self._ensure_root()
        if stage in (None, "fit") and self.train_dataset is None:
            self.train_dataset = self._dataset("train")
        if stage in (None, "fit", "validate") and self.val_dataset is None:
            self.val_dataset = self._dataset("val")

    def _rank_world(self) -> tuple[int, int]:
        trainer = self.trainer
        if trainer is None:
            return 0, 1
        connector = getattr(trainer, "_accelerator_connector", None)
        if getattr(connector, "use_distributed_sampler", False) and getattr(
            connector, "is_distributed", False
        ):
            raise RuntimeError(
                f"{type(self).__name__} shards the data itself: create the Trainer with "
                f"use_distributed_sampler=False (Lightning would otherwise shard it twice)"
            )
        return int(trainer.global_rank), int(trainer.world_size)

    def _loader_kwargs(self, *entropy: int) -> dict:
        pin = torch.cuda.is_available() if self.pin_memory is None else self.pin_memory
        return {
            "num_workers": self.num_workers,
            "pin_memory": pin,
            "persistent_workers": self.persistent_workers and self.num_workers > 0,
            "worker_init_fn": seed_worker,
            "generator": torch.Generator().manual_seed(_stream_seed(*entropy)),
        }

    def _require(self, dataset: Dataset | None, split: str) -> Dataset:
        if dataset is None:
            stage = "'fit'" if split == "train" else "'fit' or 'validate'"
            raise RuntimeError(f"{type(self).__name__}: call setup({stage}) before the {split} dataloader")
        return dataset

    def _progress(self, loader: ResumableDataLoader) -> tuple[int, int, int]:
        trainer = self.trainer
        if trainer is None:  # unit use: the sampler's epoch, nothing trained in it yet
            return loader.sampler.epoch, 0, len(loader)
        return (
            trainer.current_epoch,
            trainer.fit_loop.epoch_loop.batch_progress.current.processed,
            trainer.num_training_batches,
        )

    def train_dataloader(self) -> ResumableDataLoader:
        dataset = self._require(self.train_dataset, "train")
        rank, world = self._rank_world()
        sampler = ShardedSampler(
            len(dataset), shuffle=True, seed=self.seed, rank=rank, world_size=world, drop_last=True
        )
        if len(sampler) < self.batch_size:
            raise ValueError(
                f"{type(self).__name__}: {len(dataset)} training samples over {world} "
                f"process(es) give {len(sampler)} per process, fewer than "
                f"data.batch_size={self.batch_size}"
            )
        loader = ResumableDataLoader(
            dataset,
            batch_size=self.batch_size,
            sampler=sampler,
            drop_last=True,
            progress=lambda: self._progress(loader),
            **self._loader_kwargs(self.seed, rank),
        )
        return loader

    def val_dataloader(self) -> DataLoader:
        dataset = self._require(self.val_dataset, "val")
        rank, world = self._rank_world()
        sampler = ShardedSampler(
            len(dataset), shuffle=False, seed=self.seed, rank=rank, world_size=world, drop_last=False
        )
        return DataLoader(
            dataset,
            batch_size=self.val_batch_size,
            sampler=sampler,
            drop_last=False,
            **self._loader_kwargs(self.seed, rank, 1),
        )


class DTUDataModule(MVSDataModule):
    """DTU training and validation on the MVSNet-preprocessed training set (:class:`DTUTrainDataset`).

    Args:
        root: the ``dtu_training`` folder (``Cameras/``, ``Rectified/``, ``Depths_raw/``).
        train_scans, val_scans: scans as numbers (``1``) or names (``"scan1"``); each must have
            ``Rectified/scan{n}_train/`` and ``Depths_raw/scan{n}/``.
        num_views_net, num_gc_views, val_views: see :class:`MVSDataModule` (reference: M + 1 views in
            validation, ``val_views="all"``).
        lights, val_lights: light indices (each a separate sample) in training / validation.
        interval_scale: multiplies the cameras' depth interval.
        num_depth: D, number of hypotheses.
        train_crop: ``[h, w]``: training samples cut to a random window (:class:`DTUTrainDataset`'s
            ``crop``; validation sees whole images); ``None`` (the reference): whole images.
        batch_size, val_batch_size, num_workers, pin_memory, persistent_workers, seed: see
            :class:`MVSDataModule`.
    """

    metrics = "dtu"

    def __init__(
        self,
        root: PathLike | None,
        train_scans: Sequence[int | str],
        val_scans: Sequence[int | str],
        num_views_net: int = 5,
        num_gc_views: int = 8,
        val_views: str = "all",
        lights: Iterable[int] = tuple(range(7)),
        val_lights: Iterable[int] = tuple(range(7)),
        interval_scale: float = 1.06,
        num_depth: int = 192,
        train_crop: Sequence[int] | None = None,
        batch_size: int = 1,
        val_batch_size: int | None = None,
        num_workers: int = 4,
        pin_memory: bool | None = None,
        persistent_workers: bool = True,
        seed: int = 0,
    ) -> None:
        super().__init__(
            num_views_net=num_views_net,
            num_gc_views=num_gc_views,
            val_views=val_views,
            batch_size=batch_size,
            val_batch_size=val_batch_size,
            num_workers=num_workers,
            pin_memory=pin_memory,
            persistent_workers=persistent_workers,
            seed=seed,
        )
        self.train_scans = _scans("train_scans", train_scans)
        self.val_scans = _scans("val_scans", val_scans)
        self.lights = _lights("lights", lights)
        self.val_lights = _lights("val_lights", val_lights)
        self.interval_scale = _positive("interval_scale", interval_scale)
        self.num_depth = _int("num_depth", num_depth, 1)
        self.train_crop = _crop("train_crop", train_crop)
        self.root = _root(root, DTU_EXPECTED, DTU_HINT)
        if self._check_on_init:
            self._check_layout()

    def _check_layout(self) -> None:
        root = self.root
        _check_root_folder(root, DTU_EXPECTED, DTU_HINT)
        items = {
            "Cameras/pair.txt": Path.is_file,
            "Cameras/train/": Path.is_dir,
            "Rectified/": Path.is_dir,
            "Depths_raw/": Path.is_dir,
        }
        missing = [item for item, ok in items.items() if not ok(root / item)]
        if missing:
            raise DatasetLayoutError.at(
                "data.root",
                f"not the DTU training layout, missing {', '.join(missing)}",
                DTU_EXPECTED,
                DTU_HINT,
                value=root,
            )
        for key, scans in (("data.train_scans", self.train_scans), ("data.val_scans", self.val_scans)):
            absent = [
                (scan, folder)
                for scan in scans
                for folder in (root / "Rectified" / f"{scan}_train", root / "Depths_raw" / scan)
                if not folder.is_dir()
            ]
            if absent:
                scan, folder = absent[0]
                names = sorted({s for s, _ in absent}, key=scans.index)
                raise DatasetLayoutError.at(
                    key,
                    f"{scan} is listed but {folder} does not exist ({len(names)} of {len(scans)} listed "
                    f"scans have missing folders: {', '.join(names)})",
                    f"Rectified/scanN_train/ and Depths_raw/scanN/ under data.root={root} for every listed "
                    f"scan",
                )

    def _dataset(self, split: str) -> DTUTrainDataset:
        train = split == "train"
        return DTUTrainDataset(
            self.root,
            self.train_scans if train else self.val_scans,
            num_views_net=self.num_views_net if train else self.val_num_views_net,
            num_gc_views=self.num_gc_views,
            lights=self.lights if train else self.val_lights,
            interval_scale=self.interval_scale,
            num_depth=self.num_depth,
            crop=self.train_crop if train else None,
        )


class BlendedMVSDataModule(MVSDataModule):
    """BlendedMVS (low-res) fine-tuning and validation (:class:`BlendedMVSDataset`).

    Args:
        root: the dataset folder (one folder per scene).
        train_list, val_list: files with one scene name per line; relative paths are taken under ``root``.
        num_views_net, num_gc_views, val_views: see :class:`MVSDataModule` (reference: N = 7, M = N - 1 = 6,
            the same N in validation, ``val_views="net"``).
        num_depth: D; the per-sample depth range comes from each reference camera.
        batch_size, val_batch_size, num_workers, pin_memory, persistent_workers, seed: see
            :class:`MVSDataModule`.
    """

    metrics = "blendedmvs"

    def __init__(
        self,
        root: PathLike | None,
        train_list: PathLike = "training_list.txt",
        val_list: PathLike = "validation_list.txt",
        num_views_net: int = 7,
        num_gc_views: int = 6,
        val_views: str = "net",
        num_depth: int = 128,
        batch_size: int = 1,
        val_batch_size: int | None = None,
        num_workers: int = 4,
        pin_memory: bool | None = None,
        persistent_workers: bool = True,
        seed: int = 0,
    ) -> None:
        super().__init__(
            num_views_net=num_views_net,
            num_gc_views=num_gc_views,
            val_views=val_views,
            batch_size=batch_size,
            val_batch_size=val_batch_size,
            num_workers=num_workers,
            pin_memory=pin_memory,
            persistent_workers=persistent_workers,
            seed=seed,
        )
        self.num_depth = _int("num_depth", num_depth, 1)
        self.root = _root(root, BLENDED_EXPECTED, BLENDED_HINT)
        self.train_list = self.root / Path(train_list).expanduser()  # an absolute path replaces root
        self.val_list = self.root / Path(val_list).expanduser()
        self.train_scenes: list[str] = []
        self.val_scenes: list[str] = []
        if self._check_on_init:
            self._check_layout()

    def _check_layout(self) -> None:
        _check_root_folder(self.root, BLENDED_EXPECTED, BLENDED_HINT)
        scenes = {}
        for key, path in (("data.train_list", self.train_list), ("data.val_list", self.val_list)):
            if not path.is_file():
                raise DatasetLayoutError.at(
                    key,
                    f"list file {path} not found (data.root={self.root})",
                    BLENDED_EXPECTED,
                    BLENDED_HINT,
                    value=os.fspath(path),
                )
            scenes[key] = path.read_text().split()
            if not scenes[key]:
                raise DatasetLayoutError.at(
                    key, "the list file names no scene", BLENDED_EXPECTED, BLENDED_HINT, value=os.fspath(path)
                )
            for scene in scenes[key]:
                items = ("blended_images", "cams", "rendered_depth_maps", "cams/pair.txt")
                missing = [self.root / scene / i for i in items if not (self.root / scene / i).exists()]
                if missing:
                    raise DatasetLayoutError.at(
                        key,
                        f"scene {scene} is listed but {missing[0]} does not exist",
                        BLENDED_EXPECTED,
                        value=os.fspath(path),
                    )
        self.train_scenes, self.val_scenes = scenes["data.train_list"], scenes["data.val_list"]

    def _dataset(self, split: str) -> BlendedMVSDataset:
        train = split == "train"
        return BlendedMVSDataset(
            self.root,
            self.train_scenes if train else self.val_scenes,
            num_views_net=self.num_views_net if train else self.val_num_views_net,
            num_gc_views=self.num_gc_views,
            num_depth=self.num_depth,
        )


class _Synthetic:
    """Generation once into ``cache_dir`` (through :func:`gcmvs.data.cache.ensure_synthetic`), then the real
    DataModule on that folder: in :meth:`prepare_data` and ensured (a no-op when complete) in ``setup()``."""

    _check_on_init = False
    _format: ClassVar[str]

    def _synthetic_root(
        self,
        cache_dir: PathLike | None,
        scenes: int,
        views: int,
        height: int,
        width: int,
        generator_seed: int,
        style: str = "default",
    ) -> Path:
        if cache_dir is None or (isinstance(cache_dir, str) and cache_dir.strip() in ("", "???")):
            raise ValueError("data.cache_dir must be set: the folder the synthetic scenes are generated into")
        self.cache_dir = Path(cache_dir).expanduser()
        self.scenes = _int("scenes", scenes, 1)
        self.views = _int("views", views, 2)
        self.height, self.width = _int("height", height, 4), _int("width", width, 4)
        self.generator_seed = _int("generator_seed", generator_seed, 0)
        try:
            check_style(self._format, style)
        except ValueError as err:
            raise ValueError(f"data.style: {err}") from None
        self.style = style
        return self.cache_dir / synthetic_name(
            self._format, self.scenes, self.views, self.height, self.width, self.generator_seed, style
        )

    def _check_views(self: Any) -> None:
        listed = min(self.views - 1, NUM_NEIGHBOURS)  # sources per reference in the generated pair files
        needed = self.num_views - 1  # training and validation ("all" feeds the same V views) alike
        if listed < needed:
            raise ValueError(
                f"data.views={self.views}: the generated pair files list {listed} sources per "
                f"view, fewer than the {needed} needed (num_views_net={self.num_views_net}, "
                f"num_gc_views={self.num_gc_views}); need views >= {needed + 1} and "
                f"max(num_views_net - 1, num_gc_views) <= {NUM_NEIGHBOURS}"
            )

    def ensure_generated(self) -> Path:
        """Generate the scenes unless a complete copy exists (safe with concurrent processes)."""
        return ensure_synthetic(
            self.cache_dir,
            self._format,
            self.scenes,
            self.views,
            self.height,
            self.width,
            self.generator_seed,
            style=self.style,
            log=rank_zero_info,
        )

    def prepare_data(self) -> None:
        self.ensure_generated()

    def _ensure_root(self: Any) -> None:
        self.ensure_generated()
        self._check_layout()


class SyntheticDTUDataModule(_Synthetic, DTUDataModule):
    """:class:`DTUDataModule` on synthetic scans generated once into ``cache_dir / <settings name>``.

    Args:
        cache_dir: parent folder of the generated datasets.
        scenes, views, height, width: generator settings (scans 1..scenes; H x W = 512s x 640s, W a
            multiple of 80).
        generator_seed: fixes every generated file (the data order has its own ``seed``).
        train_scans, val_scans: default all scans but the last / the last (scan 1 for both when
            ``scenes == 1``).
        **kwargs: the other :class:`DTUDataModule` arguments (not ``root``).
    """

    _format = "dtu"

    def __init__(
        self,
        cache_dir: PathLike,
        scenes: int = 3,
        views: int = 16,
        height: int = 128,
        width: int = 160,
        generator_seed: int = 0,
        train_scans: Sequence[int | str] | None = None,
        val_scans: Sequence[int | str] | None = None,
        **kwargs: Any,
    ) -> None:
        root = self._synthetic_root(cache_dir, scenes, views, height, width, generator_seed)
        try:
            dtu_crop(self.height, self.width)
        except ValueError as err:
            raise ValueError(f"data.height, data.width: {err}") from None
        last = self.scenes
        train_scans = list(range(1, max(last, 2))) if train_scans is None else train_scans
        val_scans = [last] if val_scans is None else val_scans
        super().__init__(root, train_scans, val_scans, **kwargs)
        if self.train_crop and (self.train_crop[0] > self.height or self.train_crop[1] > self.width):
            raise ValueError(
                f"data.train_crop {list(self.train_crop)} is larger than the "
                f"{self.height}x{self.width} images (data.height, data.width)"
            )
        valid = {f"scan{i}" for i in range(1, last + 1)}
        for key, scans in (("train_scans", self.train_scans), ("val_scans", self.val_scans)):
            if not set(scans) <= valid:
                raise ValueError(
                    f"data.{key}: {sorted(set(scans) - valid)} not among the generated scans "
                    f"1..{last} (data.scenes={last})"
                )
        self._check_views()


class SyntheticBlendedMVSDataModule(_Synthetic, BlendedMVSDataModule):
    """:class:`BlendedMVSDataModule` on synthetic scenes generated once into ``cache_dir / <settings name>``.

    The generator writes ``training_list.txt`` and ``validation_list.txt`` (about 1/8 of the scenes, at least
    one), so ``scenes`` must be at least 2 unless the lists are overridden.

    Args:
        cache_dir: parent folder of the generated datasets.
        scenes, views, height, width: generator settings.
        generator_seed: fixes every generated file (the data order has its own ``seed``).
        style: scene style (``default`` or ``easy``, see :data:`gcmvs.data.synthetic.layouts.STYLES`).
        **kwargs: the other :class:`BlendedMVSDataModule` arguments (not ``root``).
    """

    _format = "blendedmvs"

    def __init__(
        self,
        cache_dir: PathLike,
        scenes: int = 3,
        views: int = 16,
        height: int = 128,
        width: int = 160,
        generator_seed: int = 0,
        style: str = "default",
        **kwargs: Any,
    ) -> None:
        root = self._synthetic_root(cache_dir, scenes, views, height, width, generator_seed, style)
        super().__init__(root, **kwargs)
        if self.scenes < 2 and self.val_list.name == "validation_list.txt":
            raise ValueError(
                f"data.scenes={self.scenes}: the generator's validation_list.txt needs at "
                f"least 2 scenes (or set data.val_list=training_list.txt)"
            )
        self._check_views()
