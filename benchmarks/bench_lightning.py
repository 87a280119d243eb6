"""What the Lightning platform costs per training step, against the bare model + loss + Adam loop.

Run ``python -m benchmarks.bench_lightning [--steps N] [--height H --width W]``. Both loops train GC-MVSNet
with the paper's GC-weighted cross-entropy (N = 5, M = 8, B = 1, 128x160 by default) on the same batches of a
synthetic DTU scan, held in memory so that loading is not timed (``bench_loading`` times it). The Lightning
loop is ``gcmvs.lit.MVSModule`` under a ``Trainer`` with the platform's callbacks that act per step (logging,
LR monitor, the non-finite-loss check); the step time is measured from ``on_train_batch_start`` to
``on_train_batch_end``, the bare one around forward, loss, backward and the optimiser step. Medians after
two warm-up steps; the bare loop runs before and after the Lightning one (the machine's speed drifts), and the
overhead is relative to the mean of its two medians.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import lightning as L
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from torch.utils.data import DataLoader

from gcmvs.data.cache import ensure_synthetic
from gcmvs.data.datasets import DTUTrainDataset
from gcmvs.lit.module import MVSModule

CONF = Path(__file__).resolve().parents[1] / "conf"
WARMUP = 2


def _pipeline(num_gc_views: int):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=[f"gc.num_gc_views={num_gc_views}"])
    torch.manual_seed(0)
    return instantiate(cfg.model), instantiate(cfg.loss)


def bare_steps(batches: list[dict], num_gc_views: int) -> list[float]:
    model, loss_fn = _pipeline(num_gc_views)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, weight_decay=1e-4)
    times = []
    for batch in batches:
        t0 = time.perf_counter()
        loss, _ = loss_fn(model(batch), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return times


class _StepTimer(L.Callback):
    def __init__(self) -> None:
        self.times: list[float] = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self._t0 = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.times.append(time.perf_counter() - self._t0)


def lightning_steps(batches: list[dict], num_gc_views: int) -> list[float]:
    model, loss_fn = _pipeline(num_gc_views)
    module = MVSModule(model, loss_fn, metrics="dtu")
    timer = _StepTimer()
    logger = L.pytorch.loggers.CSVLogger(tempfile.mkdtemp(prefix="gcmvs-bench-"))  # the default logger
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        max_steps=len(batches),
        limit_val_batches=0,
        num_sanity_val_steps=0,
        logger=logger,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        log_every_n_steps=1,
        callbacks=[timer, L.pytorch.callbacks.LearningRateMonitor("step")],
    )
    loader = DataLoader(batches, batch_size=None, shuffle=False)  # the same in-memory batches, in order
    trainer.fit(module, train_dataloaders=loader)
    return timer.times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=8, help="timed steps after the warm-up (default 8)")
    parser.add_argument("--height", type=int, default=128)
    parser.add_argument("--width", type=int, default=160)
    args = parser.parse_args()
    torch.set_num_threads(torch.get_num_threads())

    root = ensure_synthetic(
        Path("cache/bench"), "dtu", scenes=1, views=16, height=args.height, width=args.width, seed=0
    )
    data = DTUTrainDataset(root, [1], num_views_net=5, num_gc_views=8, lights=[3])
    collate = torch.utils.data.default_collate
    batches = [collate([data[i]]) for i in range(WARMUP + args.steps)]

    before = statistics.median(bare_steps(batches, 8)[WARMUP:])
    li = statistics.median(lightning_steps(batches, 8)[WARMUP:])
    after = statistics.median(bare_steps(batches, 8)[WARMUP:])
    b = (before + after) / 2
    print(
        f"training step, GC-MVSNet + GC cross-entropy, N=5 M=8 B=1 {args.height}x{args.width}, "
        f"{torch.get_num_threads()} threads, median of {args.steps}:"
    )
    print(
        f"  bare model + loss + Adam : {b * 1000:8.1f} ms "
        f"(before {before * 1000:.1f}, after {after * 1000:.1f})"
    )
    print(f"  MVSModule under Trainer  : {li * 1000:8.1f} ms")
    print(f"  Lightning overhead       : {(li - b) / b * 100:+8.1f} %")


if __name__ == "__main__":
    main()
