"""``MVSModule``: the LightningModule that trains any gcmvs network with any gcmvs loss (and GC penalty).

The network, the loss and the penalty stay plain PyTorch (``gcmvs.models``, ``gcmvs.losses``,
``gcmvs.consistency``); this module adds the optimiser and its per-iteration schedule, the metrics, and the
checks a long run needs (a non-finite loss stops it, naming the batch and the last good checkpoint).

Logged names carry their unit and direction: ``train/loss``, ``val/loss``, ``val/abs_err_mm``,
``val/pct_err_above_2mm`` … (DTU), ``val/epe_intervals``, ``val/e1_pct_above_1_interval`` … (BlendedMVS),
``val/stage{k}/mean_penalty`` (mean ξp over valid pixels), ``val/stage{k}/inconsistent_pct`` (share of
judged (pixel, view) pairs found inconsistent). Validation metrics are torchmetrics objects with
sum-reduced states, averaged over every validation batch and exact under DDP.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import lightning as L
import torch
from torch import Tensor, nn
from torchmetrics import MeanMetric

from gcmvs.lit.optim import warmup_multistep
from gcmvs.losses import MultiStageLoss
from gcmvs.metrics import DepthErrorMetric, IntervalErrorMetric

__all__ = ["MVSModule", "NonFiniteLossError"]

STAGE_KEYS = ("mean_penalty", "gc_inconsistent_frac")


class NonFiniteLossError(RuntimeError):
    """The training loss became NaN or infinite; the message names the step, the batch and a checkpoint."""


class MVSModule(L.LightningModule):
    """Train / validate ``model`` with ``loss`` (the reference's optimisation: Adam, warm-up, step decay).

    Args:
        model: a gcmvs network (``forward(batch) -> {stage: {"depth", "prob_volume", ...}}``).
        loss: a :class:`~gcmvs.losses.MultiStageLoss` (its ``penalty`` is the GC penalty, or None).
        lr: Adam learning rate (reference 1e-3; fine-tunes 1e-4).
        weight_decay: Adam's coupled L2 weight decay (reference 1e-4).
        betas: Adam betas.
        lr_milestones: epochs after which the rate is multiplied by ``lr_gamma`` (fractions allowed).
        lr_gamma: decay factor (reference 0.5).
        warmup_iters: linear warm-up steps (reference 500).
        warmup_factor: warm-up start factor (reference 1/3).
        metrics: ``"auto"`` (the DataModule's ``metrics`` attribute), ``"dtu"`` (errors in mm) or
            ``"blendedmvs"`` (errors in depth intervals).
        metric_reduction: ``"image"`` (per image, then averaged: the reference) or ``"pixel"`` (pooled).
        val_penalty: compute the GC penalty and the GC-weighted loss in validation too (the reference does).
    """

    def __init__(
        self,
        model: nn.Module,
        loss: MultiStageLoss,
        lr: float = 1e-3,
        weight_decay: float = 1e-4,
        betas: Sequence[float] = (0.9, 0.999),
        lr_milestones: Sequence[float] = (10, 12, 14),
        lr_gamma: float = 0.5,
        warmup_iters: int = 500,
        warmup_factor: float = 1 / 3,
        metrics: str = "auto",
        metric_reduction: str = "image",
        val_penalty: bool = True,
    ) -> None:
        super().__init__()
        if metrics not in ("auto", "dtu", "blendedmvs"):
            raise ValueError(f"module.metrics must be 'auto', 'dtu' or 'blendedmvs', got {metrics!r}")
        self.model = model
        self.loss = loss
        self.optim = {"lr": float(lr), "weight_decay": float(weight_decay), "betas": tuple(betas)}
        self.schedule = {
            "milestones": [float(m) for m in lr_milestones],
            "gamma": float(lr_gamma),
            "warmup_iters": int(warmup_iters),
            "warmup_factor": float(warmup_factor),
        }
        self.metric_kind = metrics
        self.metric_reduction = metric_reduction
        self.val_penalty = val_penalty
        self.val_metrics: nn.Module | None = None
        self.val_means = nn.ModuleDict()

    # --- set-up
    def setup(self, stage: str) -> None:
        if self.val_metrics is None:
            kind = self.metric_kind
            if kind == "auto":
                datamodule = self.trainer.datamodule if self._trainer is not None else None
                kind = getattr(datamodule, "metrics", None)
                if kind not in ("dtu", "blendedmvs"):
                    raise ValueError(
                        "module.metrics='auto' needs a DataModule with a 'metrics' attribute "
                        f"('dtu' or 'blendedmvs'), got {kind!r}: set module.metrics"
                    )
            self.metric_kind = kind
            cls = DepthErrorMetric if kind == "dtu" else IntervalErrorMetric
            self.val_metrics = cls(reduction=self.metric_reduction)

    def configure_optimizers(self):
        params = [p for p in self.parameters() if p.requires_grad]
        optimizer = torch.optim.Adam(
            params, lr=self.optim["lr"], betas=self.optim["betas"], weight_decay=self.optim["weight_decay"]
        )
        scheduler = warmup_multistep(optimizer, self._steps_per_epoch(), **self.schedule)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}

    def _steps_per_epoch(self) -> int:
        """Optimiser steps per epoch, without ``trainer.estimated_stepping_batches``: that sets up the fit
        loop's data before a checkpoint is restored, and Lightning then drops the saved data-order state."""
        trainer = self.trainer
        datamodule = getattr(trainer, "datamodule", None)
        if datamodule is None:
            return max(1, round(trainer.estimated_stepping_batches / max(1, trainer.max_epochs or 1)))
        batches = len(datamodule.train_dataloader())
        limit = trainer.limit_train_batches
        batches = min(batches, limit) if isinstance(limit, int) else int(batches * limit)
        return max(1, math.ceil(batches / trainer.accumulate_grad_batches))

    # --- steps
    def forward(self, batch: Mapping) -> dict:
        return self.model(batch)

    def training_step(self, batch: Mapping, batch_idx: int) -> Tensor:
        outputs = self.model(batch)
        loss, logs = self.loss(outputs, batch)
        if not torch.isfinite(loss):
            raise NonFiniteLossError(self._non_finite_message(loss, batch, batch_idx))
        size = len(batch["depth_values"])
        self.log("train/loss", loss, prog_bar=True, batch_size=size)
        self.log_dict({f"train/{k}": v for k, v in logs.items() if k != "loss"}, batch_size=size)
        return loss

    def validation_step(self, batch: Mapping, batch_idx: int) -> dict:
        outputs = self.model(batch)
        penalty = self.loss.penalty
        if not self.val_penalty:
            self.loss.penalty = None
        try:
            loss, logs = self.loss(outputs, batch)
        finally:
            self.loss.penalty = penalty
        size = len(batch["depth_values"])
        self._mean("loss").update(loss.detach(), size)
        for key, value in logs.items():
            stage, _, name = key.partition("/")
            if name in STAGE_KEYS:
                scale = 100.0 if name == "gc_inconsistent_frac" else 1.0
                label = "inconsistent_pct" if name == "gc_inconsistent_frac" else name
                self._mean(f"{stage}/{label}").update(value * scale, size)
        last = outputs[max(outputs)]  # "stage3": the final, full-resolution stage
        gt, mask = batch["depth"][max(outputs)], batch["mask"][max(outputs)]
        if self.metric_kind == "dtu":
            self.val_metrics.update(last["depth"], gt, mask)
        else:
            # the evaluation's interval (Darmon et al.), not the hypotheses' (which follows data.num_depth)
            self.val_metrics.update(last["depth"], gt, mask, batch["eval_interval"])
        return {"outputs": outputs}

    def on_validation_epoch_end(self) -> None:
        values = {f"val/{k}": v for k, v in self.val_metrics.compute().items()}
        values.update({f"val/{k}": m.compute() for k, m in self._val_means().items()})
        self.log_dict(values, prog_bar=False)
        self.val_metrics.reset()
        for m in self._val_means().values():
            m.reset()

    # --- checkpoints
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        # what gcmvs.models.checkpoint.load_model needs to rebuild the bare network without the config
        cls = type(self.model)
        checkpoint["gcmvs"] = {
            "model_class": f"{cls.__module__}.{cls.__qualname__}",
            "model_hparams": dict(getattr(self.model, "hparams", {})),
        }

    # --- helpers
    def _mean(self, name: str) -> MeanMetric:
        key = name.replace("/", "__")  # ModuleDict keys cannot hold dots; keep them readable
        if key not in self.val_means:
            self.val_means[key] = MeanMetric().to(self.device)
        return self.val_means[key]

    def _val_means(self) -> dict[str, MeanMetric]:
        return {k.replace("__", "/"): m for k, m in self.val_means.items()}

    def _non_finite_message(self, loss: Tensor, batch: Mapping, batch_idx: int) -> str:
        samples = [
            f"{s}/view {int(v)}" + (f"/light {int(li)}" if int(li) >= 0 else "")
            for s, v, li in zip(batch["scan"], batch["ref_view"], batch["light"], strict=True)
        ]
        last = _last_checkpoint(self.trainer)
        return (
            f"training loss is {loss.item()} at step {self.global_step} (epoch {self.current_epoch}, "
            f"batch {batch_idx}); samples: {', '.join(samples)}. Last good checkpoint: "
            f"{last or 'none written yet'}. Lower module.lr, enable gradient clipping "
            f"(trainer.gradient_clip_val) or check these samples' ground truth."
        )


def _last_checkpoint(trainer: L.Trainer) -> str | None:
    paths = [
        Path(p) for cb in trainer.checkpoint_callbacks for p in (cb.last_model_path, cb.best_model_path) if p
    ]
    paths = [p for p in paths if p.is_file()]
    return str(max(paths, key=lambda p: p.stat().st_mtime)) if paths else None
