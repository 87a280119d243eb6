"""Training-step time of each pipeline of the paper's Table 6, and the GC penalty's time and share of it.

Run ``python -m benchmarks.bench_pipelines [--repeats N] [--cpu-only]``. One synthetic DTU sample at 128×160
(generated in a temporary folder), B=1, N=5 network views, M=8 GC views. Models and losses come from the Hydra
configs (``conf/train.yaml`` with ``model=…  loss=…  gc=default``); a step is forward + loss + backward in
training mode. The GC time is that of the penalty calls inside the loss (three stages), timed separately;
its share is GC / step. Prints medians over ``--repeats`` steps after one warm-up step, on the CPU with
torch's thread count as set by the environment, and on CUDA (synchronised) when a GPU is present.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from torch.utils.data import default_collate

from gcmvs.data.datasets import DTUTrainDataset
from gcmvs.data.synthetic import generate

CONF = Path(__file__).resolve().parents[1] / "conf"
ROWS = {  # Table 6 row -> (model, loss)
    "CasMVSNet": ("casmvsnet", "smooth_l1"),
    "TransMVSNet": ("transmvsnet", "focal"),
    "TransMVSNet-B": ("transmvsnet", "ce"),
    "GC-MVSNet": ("gcmvsnet", "ce"),
}
NUM_VIEWS_NET, NUM_GC_VIEWS = 5, 8


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


class TimedPenalty:
    """Wraps the GC penalty callable and adds its (synchronised) wall time to ``seconds``."""

    def __init__(self, penalty, device: torch.device):
        self.penalty, self.device, self.seconds = penalty, device, 0.0

    def __call__(self, stage, depth, batch):
        _sync(self.device)
        t0 = time.perf_counter()
        out = self.penalty(stage, depth, batch)
        _sync(self.device)
        self.seconds += time.perf_counter() - t0
        return out


def make_batch(root: Path, device: torch.device) -> dict:
    generate("dtu", root, scenes=1, views=NUM_GC_VIEWS + 2, height=128, width=160, seed=0, progress=False)
    ds = DTUTrainDataset(root, [1], num_views_net=NUM_VIEWS_NET, num_gc_views=NUM_GC_VIEWS, lights=[3])
    batch = default_collate([ds[0]])
    batch["imgs"] = batch["imgs"][:, :NUM_VIEWS_NET]  # the GC uses all M + 1 cameras
    return {
        k: (
            {s: t.to(device) for s, t in v.items()}
            if isinstance(v, dict)
            else v.to(device)
            if isinstance(v, torch.Tensor)
            else v
        )
        for k, v in batch.items()
    }


def time_pipeline(
    model_name: str, loss_name: str, batch: dict, device: torch.device, repeats: int
) -> tuple[float, float]:
    """Median step time and median GC time (seconds) of one pipeline with ``gc=default``."""
    overrides = [f"model={model_name}", f"loss={loss_name}", "gc=default", f"gc.num_gc_views={NUM_GC_VIEWS}"]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=overrides)
    torch.manual_seed(0)
    model = instantiate(cfg.model).to(device).train()
    loss_fn = instantiate(cfg.loss)
    timer = TimedPenalty(loss_fn.penalty, device)
    loss_fn.penalty = timer
    steps, gcs = [], []
    for i in range(repeats + 1):  # the first step warms up allocator and thread pools
        model.zero_grad(set_to_none=True)
        timer.seconds = 0.0
        _sync(device)
        t0 = time.perf_counter()
        loss, _ = loss_fn(model(batch), batch)
        loss.backward()
        _sync(device)
        if i:
            steps.append(time.perf_counter() - t0)
            gcs.append(timer.seconds)
    return statistics.median(steps), statistics.median(gcs)


def run(device: torch.device, repeats: int) -> None:
    label = "cpu" if device.type == "cpu" else torch.cuda.get_device_name(device)
    threads = f", {torch.get_num_threads()} threads" if device.type == "cpu" else ""
    print(
        f"device: {label}{threads}; B=1, N={NUM_VIEWS_NET}, M={NUM_GC_VIEWS}, 128x160, "
        f"median of {repeats} steps"
    )
    with tempfile.TemporaryDirectory() as tmp:
        batch = make_batch(Path(tmp), device)
    print(f"{'pipeline':<14} {'model':<12} {'loss':<10} {'step s':>8} {'GC s':>8} {'GC share':>9}")
    for row, (model_name, loss_name) in ROWS.items():
        step, gc = time_pipeline(model_name, loss_name, batch, device, repeats)
        print(f"{row:<14} {model_name:<12} {loss_name:<10} {step:8.3f} {gc:8.4f} {100 * gc / step:8.1f}%")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Table 6 pipelines: training-step and GC timings")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--cpu-only", action="store_true", help="skip the CUDA run even when a GPU is present"
    )
    args = parser.parse_args(argv)
    run(torch.device("cpu"), args.repeats)
    if torch.cuda.is_available() and not args.cpu_only:
        run(torch.device("cuda"), max(args.repeats, 10))


if __name__ == "__main__":
    main()
