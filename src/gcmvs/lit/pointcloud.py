"""DTU point-cloud metrics during training: accuracy, completeness and overall of the validation scans.

After the validation of every ``every_n_epochs``-th epoch, :class:`PointCloudMetrics` runs the evaluation
pipeline in this process on the current weights — inference with the test-time cascade settings
(:func:`gcmvs.inference.infer_views`), then fusion and the DTU scorer
(:func:`gcmvs.reconstruct.reconstruct_dtu`) — and logs, through
``pl_module.log`` (hence every logger, ``trainer.callback_metrics`` and ``metrics.json``)::

    val/pointcloud/acc_mm, val/pointcloud/comp_mm, val/pointcloud/overall_mm   over the scans (MATLAB summary)
    val/pointcloud/scan{n}/overall_mm                                           per scan

A scan whose fusion keeps no point (an early, barely trained network) scores NaN, with a warning; the means
are then NaN too (the policy of :mod:`gcmvs.reconstruct`: means over a changing subset of scans would not
compare across epochs).

Files under ``folder``: ``mvsnet{scan:03d}_l3.ply``, the clouds of the last evaluation (replaced atomically;
``python -m gcmvs.evaluate dtu --recon FOLDER --gt GT_ROOT`` rescores them), and ``scores.json`` (epoch, step,
per-scan rows in float64, NaN as null). Depth maps go to a hidden temporary folder beside them, removed once
fused.

Scenes: ``scenes_root`` holds the scans in the MVSNet DTU test layout (``scan{n}/images/``, ``cams/``,
``pair.txt``) and ``gt_root`` the evaluation ground truth (``Points/stl/``, ``ObsMask/``). Both left null with
a synthetic DTU DataModule: its scans are written in the DTU test layout, with their ground truth, into the
same cache with the same generator settings (``dtu`` and ``dtu_test`` share their random streams, so scan n
is the same scene and rig as the training set's scan n). Every configured file is checked in ``setup``, so a
wrong path fails when fitting starts, not after an epoch.

DDP: only global rank 0 infers, fuses and scores; the other ranks wait for its result (a broadcast, bounded by
the process group's timeout) and log the same values, so every rank has the same metrics.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import lightning as L
import torch
from lightning.pytorch.utilities import rank_zero_info
from torch import nn

from gcmvs.atomic import write_json
from gcmvs.config import ConfigError
from gcmvs.data.datasets import dtu_scan_name

__all__ = ["PREFIX", "PointCloudMetrics", "pointcloud_metrics"]

PREFIX = "val/pointcloud"
KEY = "callbacks.pointcloud"  # where conf/callbacks/pointcloud/*.yaml put it: error messages name it
log = logging.getLogger(__name__)


def _scan_number(scan: int | str) -> int:
    try:
        return int(dtu_scan_name(scan).removeprefix("scan"))
    except (TypeError, ValueError):
        raise ConfigError(
            f"{KEY}.scans: {scan!r} is not a DTU scan (a number such as 1, or 'scan1')"
        ) from None


def _json_number(value):
    """NaN as null: strict JSON has no NaN."""
    return None if isinstance(value, float) and math.isnan(value) else value


def pointcloud_metrics(rows: Sequence[Mapping]) -> dict[str, float]:
    """The logged values of per-scan rows ``{"scan", "acc", "comp", "overall", ...}`` (module docstring)."""
    from gcmvs.evaluation import mean_scores

    means = mean_scores(rows)
    values = {f"{PREFIX}/{k}_mm": float(means[k]) for k in ("acc", "comp", "overall")}
    values.update({f"{PREFIX}/scan{r['scan']}/overall_mm": float(r["overall"]) for r in rows})
    return values


class PointCloudMetrics(L.Callback):
    """Fuse and score the validation scans every ``every_n_epochs`` epochs (module docstring).

    Args:
        folder: where the fused clouds, ``scores.json`` and the temporary depth maps go (in the run folder).
        scenes_root: the scans in the MVSNet DTU test layout; null with ``gt_root`` null: generated from a
            synthetic DTU DataModule.
        gt_root: the DTU evaluation root (``Points/stl/``, ``ObsMask/``; ``SampleSet/MVS Data``).
        scans: DTU scans (numbers or ``scanN``); null: the DataModule's ``val_scans``.
        every_n_epochs: evaluate after the validations of epochs K-1, 2K-1, … (0-based), i.e. every K-th
            epoch; ``trainer.validate`` always evaluates.
        num_views, num_depth, interval_scale, max_size: the test scenes
            (:class:`~gcmvs.data.testsets.MVSTestDataset`; the reference DTU test: 5, 192, 1.06, 864×1152).
        ndepths, depth_interval_ratios: test-time cascade settings (same weights); null keeps the training's.
        method: fusion method (``normal``, ``dynamic`` or ``fusibile``, the paper's DTU fusion).
        fusion: the method's thresholds (:func:`gcmvs.fusion.fusion_params`); empty: its defaults.
        precision: inference autocast, ``32``, ``bf16`` or ``16``.
        batch_size, num_workers: of the inference DataLoader.
    """

    def __init__(
        self,
        folder: str | os.PathLike,
        scenes_root: str | os.PathLike | None = None,
        gt_root: str | os.PathLike | None = None,
        scans: Sequence[int | str] | None = None,
        every_n_epochs: int = 1,
        num_views: int = 5,
        num_depth: int = 192,
        interval_scale: float = 1.06,
        max_size: Sequence[int] | None = (864, 1152),
        ndepths: Sequence[int] | None = None,
        depth_interval_ratios: Sequence[float] | None = None,
        method: str = "normal",
        fusion: Mapping | None = None,
        precision: str | int = 32,
        batch_size: int = 1,
        num_workers: int = 0,
    ) -> None:
        from gcmvs.fusion import fusion_params
        from gcmvs.inference import autocast_dtype

        if isinstance(every_n_epochs, bool) or not isinstance(every_n_epochs, int) or every_n_epochs < 1:
            raise ConfigError(f"{KEY}.every_n_epochs must be an integer >= 1, got {every_n_epochs!r}")
        self.fusion = dict(fusion or {})
        try:
            fusion_params(method, **self.fusion)  # a wrong method or threshold fails here, not after an epoch
            self.dtype = autocast_dtype(precision)
        except (ValueError, TypeError) as err:
            raise ConfigError(f"{KEY}: {err}") from None
        self.folder = Path(folder)
        self.scenes_root = None if scenes_root is None else Path(scenes_root).expanduser()
        self.gt_root = None if gt_root is None else Path(gt_root).expanduser()
        self.scans = None if scans is None else [_scan_number(s) for s in scans]
        self.every_n_epochs = every_n_epochs
        self.test_set = {
            "num_views": num_views,
            "num_depth": num_depth,
            "interval_scale": interval_scale,
            "max_size": None if max_size is None else tuple(max_size),
        }
        self.cascade = {"ndepths": ndepths, "depth_interval_ratios": depth_interval_ratios}
        self.method = method
        self.batch_size, self.num_workers = batch_size, num_workers
        self.dataset = None  # the MVSTestDataset of the scans, built (and checked) in setup

    # --- set-up: every configured file is checked before training starts
    def _roots(self, datamodule) -> tuple[Path, Path]:
        from gcmvs.data.cache import ensure_synthetic
        from gcmvs.data.datamodules import SyntheticDTUDataModule

        if self.scenes_root is None and self.gt_root is None:
            if not isinstance(datamodule, SyntheticDTUDataModule):
                raise ConfigError(
                    f"{KEY}.scenes_root and {KEY}.gt_root are required with {type(datamodule).__name__}: "
                    f"scenes_root = the scans in the MVSNet DTU test layout (scanN/images/, scanN/cams/, "
                    f"scanN/pair.txt), gt_root = the DTU evaluation ground truth (SampleSet/MVS Data with "
                    f"Points/stl/ and ObsMask/); only data=synthetic derives them"
                )
            dm = datamodule
            root = ensure_synthetic(
                dm.cache_dir,
                "dtu_test",
                dm.scenes,
                dm.views,
                dm.height,
                dm.width,
                dm.generator_seed,
                log=rank_zero_info,
            )
            return root, root
        for key, value in (("scenes_root", self.scenes_root), ("gt_root", self.gt_root)):
            if value is None:
                raise ConfigError(f"{KEY}.{key} is required when the other of scenes_root / gt_root is set")
            if not value.is_dir():
                raise ConfigError(f"{KEY}.{key}={value}: no such folder")
        return self.scenes_root, self.gt_root

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        from gcmvs.data.testsets import MVSTestDataset
        from gcmvs.evaluation.dtu import dtu_gt_files

        if stage not in ("fit", "validate"):
            return
        datamodule = getattr(trainer, "datamodule", None)
        if self.scans is None:
            val_scans = getattr(datamodule, "val_scans", None)
            if not val_scans:
                raise ConfigError(
                    f"{KEY}.scans: not set and the DataModule "
                    f"({type(datamodule).__name__}) has no val_scans: list the DTU scans"
                )
            self.scans = [_scan_number(s) for s in val_scans]
        scenes_root, self.gt_root = self._roots(datamodule)
        missing = [
            path for scan in self.scans for path in dtu_gt_files(self.gt_root, scan) if not path.is_file()
        ]
        if missing:
            raise FileNotFoundError(
                f"{missing[0]}: DTU evaluation ground truth not found ({KEY}.gt_root="
                f"{self.gt_root}; {len(missing)} file(s) missing for scans {self.scans})"
            )
        self.dataset = MVSTestDataset(
            scenes_root,
            [f"scan{n}" for n in self.scans],
            cam_dir="cams",
            image_dirs=("images_post", "images"),
            depth_line="min_interval",
            range_rule="dtu",
            **self.test_set,
        )
        if trainer.is_global_zero:
            for stale in self.folder.glob(".depth-*"):  # left by a killed run
                shutil.rmtree(stale, ignore_errors=True)

    # --- the evaluation
    def _due(self, trainer: L.Trainer) -> bool:
        if trainer.sanity_checking:
            return False
        return trainer.state.fn == "validate" or (trainer.current_epoch + 1) % self.every_n_epochs == 0

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not self._due(trainer):
            return
        rows, error = None, None
        if trainer.is_global_zero:
            try:
                rows = self.evaluate(
                    pl_module.model, pl_module.device, trainer.current_epoch, trainer.global_step
                )
            except Exception as err:
                error = err
        # the other ranks wait here; a failure on rank 0 stops every rank instead of leaving them waiting
        rows, message = trainer.strategy.broadcast(
            (rows, None if error is None else f"{type(error).__name__}: {error}"), src=0
        )
        if error is not None:
            raise error
        if message is not None:
            raise RuntimeError(f"point-cloud metrics failed on rank 0: {message}")
        for key, value in pointcloud_metrics(rows).items():  # the same on every rank: their mean is the value
            pl_module.log(key, value, on_step=False, on_epoch=True, batch_size=1, sync_dist=True)

    def evaluate(self, model: nn.Module, device: torch.device, epoch: int, step: int) -> list[dict]:
        """Infer, fuse and score every scan with the weights of ``model`` (left as it is).

        Returns:
            one row per scan: ``{"scan", "n_fused", **evaluate_dtu(...)}`` (NaN scores without points).
        """
        from gcmvs.inference import infer_views, inference_model
        from gcmvs.reconstruct import reconstruct_dtu

        if self.dataset is None:
            raise RuntimeError("PointCloudMetrics: setup() has not run (it is a Lightning callback)")
        self.folder.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".depth-epoch{epoch:03d}-", dir=self.folder))
        try:
            net = inference_model(model, **self.cascade).to(device).eval()
            infer_views(
                net,
                self.dataset,
                work,
                device,
                self.dtype,
                self.batch_size,
                self.num_workers,
                overwrite=True,
                progress=False,
            )
            del net
            rows = reconstruct_dtu(
                work,
                self.scans,
                self.gt_root,
                self.folder,
                {"method": self.method, **self.fusion},
                device,
                tag=f"point-cloud metrics, epoch {epoch}",
            )
        finally:
            shutil.rmtree(work, ignore_errors=True)
        record = {
            "epoch": epoch,
            "step": step,
            "method": self.method,
            "fusion": self.fusion,
            "scans": [{k: _json_number(v) for k, v in r.items()} for r in rows],
            **{k: _json_number(v) for k, v in pointcloud_metrics(rows).items()},
        }
        write_json(self.folder / "scores.json", record)
        return rows
