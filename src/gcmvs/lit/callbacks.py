"""Callbacks of the training platform: the run record (``metrics.json``) and the depth figures.

``metrics.json`` is what sweeps, ``experiments/`` and notebooks read from a run folder (through
:mod:`gcmvs.runs`, which holds the folder's layout and the meaning of each status)::

    {"status": "running" | "finished" | "failed" | "interrupted" | "validated",
     "monitor": "val/abs_err_mm", "mode": "min", "best": {"value", "step", "epoch"},
     "final": {every val/* and train/* metric of the last validation},
     "step", "epoch", "error" (when failed), "run": {overrides, git commit, parameter counts, ...}}

It is rewritten atomically after every validation and at the end, so a killed run leaves a valid file.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path

import lightning as L
import numpy as np
import torch
from lightning.pytorch.callbacks import RichProgressBar
from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger
from matplotlib.figure import Figure

from gcmvs.atomic import atomic_path, write_json

__all__ = ["DepthFigureCallback", "ProgressBar", "RunRecord", "depth_figure"]


def _number(value) -> float | None:
    value = float(value.detach().cpu()) if isinstance(value, torch.Tensor) else float(value)
    return value if math.isfinite(value) else None


class RunRecord(L.Callback):
    """Keep ``metrics.json`` in the run folder: status, final and best metrics (module docstring).

    Args:
        path: the JSON file.
        monitor: the metric whose best value is recorded (e.g. ``val/abs_err_mm``).
        mode: ``"min"`` or ``"max"``.
        run_info: static facts stored under ``"run"`` (overrides, commit, parameter counts).
    """

    def __init__(
        self, path: str | os.PathLike, monitor: str, mode: str = "min", run_info: Mapping | None = None
    ) -> None:
        if mode not in ("min", "max"):
            raise ValueError(f"RunRecord: mode must be 'min' or 'max', got {mode!r}")
        self.path = Path(path)
        self.monitor, self.mode = monitor, mode
        self.run_info = dict(run_info or {})
        self.best: dict | None = None
        self.final: dict = {}

    def _write(self, trainer: L.Trainer, status: str, **extra) -> None:
        if not trainer.is_global_zero:
            return
        write_json(
            self.path,
            {
                "status": status,
                "monitor": self.monitor,
                "mode": self.mode,
                "best": self.best,
                "final": self.final,
                "step": trainer.global_step,
                "epoch": trainer.current_epoch,
                "run": self.run_info,
                **extra,
            },
        )

    def state_dict(self) -> dict:
        return {"best": self.best}

    def load_state_dict(self, state_dict: dict) -> None:
        self.best = state_dict.get("best")

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._write(trainer, "running")

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking:
            return
        metrics = {
            k: _number(v) for k, v in trainer.callback_metrics.items() if k.startswith(("val/", "train/"))
        }
        self.final = metrics
        value = metrics.get(self.monitor)
        if value is not None:
            better = self.best is None or (
                value < self.best["value"] if self.mode == "min" else value > self.best["value"]
            )
            if better:
                self.best = {"value": value, "step": trainer.global_step, "epoch": trainer.current_epoch}
        self._write(trainer, "validated" if trainer.state.fn == "validate" else "running")

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._write(trainer, "finished")

    def on_exception(
        self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException
    ) -> None:
        status = "interrupted" if isinstance(exception, KeyboardInterrupt) else "failed"  # both resumable
        self._write(trainer, status, error=f"{type(exception).__name__}: {exception}")


class ProgressBar(RichProgressBar):
    """Rich progress bar without the logger's version number (always "csv" here: noise)."""

    def get_metrics(self, trainer: L.Trainer, pl_module: L.LightningModule) -> dict:
        metrics = super().get_metrics(trainer, pl_module)
        metrics.pop("v_num", None)
        return metrics


# --- figures
def _masked(x: np.ndarray, mask: np.ndarray) -> np.ma.MaskedArray:
    return np.ma.masked_array(x, ~mask)


def depth_figure(
    image: np.ndarray,
    stages: Mapping[str, Mapping[str, np.ndarray]],
    max_penalty: float = 2.0,
    title: str = "",
) -> Figure:
    """Reference image, GT, prediction, |error| and ξp for each stage of one sample.

    Args:
        image: [H, W, 3] in [0, 1].
        stages: ``{stage: {"gt" [h, w], "pred" [h, w], "mask" [h, w] bool, "penalty" [h, w] (optional)}}``.
        max_penalty: top of the ξp colour scale.
        title: figure title.

    GT and prediction share one colour scale per sample (the valid GT range of the last stage), and the error
    one scale over all stages, so the panels compare directly.
    """
    last = stages[max(stages)]
    valid = last["gt"][last["mask"]]
    lo, hi = (float(valid.min()), float(valid.max())) if valid.size else (0.0, 1.0)
    errs = [np.abs(s["pred"] - s["gt"])[s["mask"]] for s in stages.values()]
    err_hi = max((float(np.percentile(e, 95)) for e in errs if e.size), default=1.0) or 1.0
    columns = ("reference image", "GT depth", "predicted depth", "|error|", "GC penalty ξp")
    fig = Figure(figsize=(3.2 * len(columns), 2.6 * len(stages)))
    axes = fig.subplots(len(stages), len(columns), squeeze=False)
    for row, (stage, s) in enumerate(stages.items()):
        panels = [
            (image, {}),
            (_masked(s["gt"], s["mask"]), {"cmap": "viridis", "vmin": lo, "vmax": hi}),
            (s["pred"], {"cmap": "viridis", "vmin": lo, "vmax": hi}),
            (_masked(np.abs(s["pred"] - s["gt"]), s["mask"]), {"cmap": "magma", "vmin": 0, "vmax": err_hi}),
            (
                _masked(s["penalty"], s["mask"]) if "penalty" in s else None,
                {"cmap": "inferno", "vmin": 1, "vmax": max_penalty},
            ),
        ]
        for col, (data, style) in enumerate(panels):
            ax = axes[row, col]
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_facecolor("black")
            if data is None:
                ax.text(
                    0.5, 0.5, "no GC penalty", ha="center", va="center", color="white", transform=ax.transAxes
                )
                continue
            shown = ax.imshow(data, **style)
            if style:
                fig.colorbar(shown, ax=ax, fraction=0.046, pad=0.02)
            if row == 0:
                ax.set_title(columns[col], fontsize=9)
        axes[row, 0].set_ylabel(stage, fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _figure_array(fig: Figure) -> np.ndarray:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


class DepthFigureCallback(L.Callback):
    """After every ``every_n_epochs``-th validation, draw the first validation sample (:func:`depth_figure`).

    The PNG goes to ``{folder}/val_epoch{e:03d}_step{s:07d}.png`` and to every TensorBoard / wandb logger.

    Args:
        folder: where the PNGs go.
        every_n_epochs: draw every this many validations.
    """

    def __init__(self, folder: str | os.PathLike, every_n_epochs: int = 1) -> None:
        self.folder = Path(folder)
        self.every_n_epochs = max(1, int(every_n_epochs))
        self.last_path: Path | None = None

    def on_validation_batch_end(
        self,
        trainer: L.Trainer,
        pl_module: L.LightningModule,
        outputs,
        batch,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        if (
            batch_idx != 0
            or trainer.sanity_checking
            or not trainer.is_global_zero
            or trainer.current_epoch % self.every_n_epochs
        ):
            return
        stages = {}
        penalty_fn = getattr(pl_module.loss, "penalty", None)
        with torch.no_grad():
            for stage, out in outputs["outputs"].items():
                s = {
                    "gt": batch["depth"][stage][:1],
                    "pred": out["depth"][:1],
                    "mask": batch["mask"][stage][:1],
                }
                if penalty_fn is not None and getattr(penalty_fn, "enabled", True):
                    s["penalty"] = penalty_fn(stage, out["depth"].detach(), batch)[0][:1]
                stages[stage] = {k: v[0].float().cpu().numpy() for k, v in s.items()}
                stages[stage]["mask"] = stages[stage]["mask"] > 0.5
        image = batch["imgs"][0, 0].permute(1, 2, 0).float().cpu().numpy()
        max_penalty = getattr(penalty_fn, "max_penalty", 2.0)
        title = (
            f"{batch['scan'][0]} view {int(batch['ref_view'][0])} — epoch {trainer.current_epoch}, "
            f"step {trainer.global_step}"
        )
        fig = depth_figure(image.clip(0, 1), stages, max_penalty, title)
        path = self.folder / f"val_epoch{trainer.current_epoch:03d}_step{trainer.global_step:07d}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=90, format="png")
        self.last_path = path
        array = None
        for logger in trainer.loggers:
            if isinstance(logger, TensorBoardLogger | WandbLogger):
                array = _figure_array(fig) if array is None else array
                if isinstance(logger, TensorBoardLogger):
                    logger.experiment.add_image("val/depth", array, trainer.global_step, dataformats="HWC")
                else:
                    logger.log_image(key="val/depth", images=[array], step=trainer.global_step)
