"""GC-MVSNet network timing on the CPU (and on CUDA when present).

Run ``python -m benchmarks.bench_model [--repeats N] [--profile]``. Cases:

- train: forward + backward of the full network, B=1, N=5 views, 128×160 (a stand-in loss: a random linear
  function of the three probability volumes, so the backward covers every parameter);
- infer: ``no_grad`` forward in eval mode, B=1, N=3, 64×96.

Prints median wall times, the split between features (FPN + FMT) and the cost-volume stages, the peak resident
memory of the process (``resource`` maxrss; a process-wide peak, so it only grows from case to case), and with
``--profile`` a ``torch.profiler`` table of the operators that take the most time in one training step.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import numpy as np
import torch

from benchmarks.compare_reference import dtu_like_cameras
from gcmvs.geometry import STAGE_SCALES, projection_matrix, scale_intrinsics
from gcmvs.models import GCMVSNet


def make_batch(views: int, height: int, width: int, device: torch.device, seed: int = 0) -> dict:
    gen = torch.Generator().manual_seed(seed)
    k, e = dtu_like_cameras(1, views, height, width)
    dv = np.arange(425.0, 425.0 + 2.65 * 192, 2.65, dtype=np.float32)[None, :192]
    batch = {"imgs": torch.rand(1, views, 3, height, width, generator=gen), "intrinsics": k, "extrinsics": e,
             "depth_values": torch.from_numpy(dv)}
    return {key: v.to(device) for key, v in batch.items()}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _median_time(fn, repeats: int, device: torch.device) -> float:
    fn()  # warm-up: allocator, thread pools, cuDNN autotuning
    times = []
    for _ in range(repeats):
        _sync(device)
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _train_step(model: GCMVSNet, batch: dict, coeffs: dict) -> None:
    model.zero_grad(set_to_none=True)
    out = model(batch)
    sum((out[s]["prob_volume"] * coeffs[s]).sum() for s in out).backward()


def _maxrss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def run(device: torch.device, repeats: int) -> None:
    torch.manual_seed(0)
    model = GCMVSNet().to(device)
    label = "cpu" if device.type == "cpu" else torch.cuda.get_device_name(device)
    threads = f", {torch.get_num_threads()} threads" if device.type == "cpu" else ""
    print(f"device: {label}{threads}")

    # Inference first: the process-wide RSS peak printed after it is its own (maxrss only grows).
    infer = make_batch(3, 64, 96, device, seed=1)
    model.eval()
    with torch.no_grad():
        t_infer = _median_time(lambda: model(infer), repeats, device)
        projs = [projection_matrix(scale_intrinsics(infer["intrinsics"], 1.0 / s), infer["extrinsics"])
                 for s in STAGE_SCALES]
        views = model.features(infer["imgs"])
        t_feat = _median_time(lambda: model.features(infer["imgs"]), repeats, device)
        t_cascade = _median_time(lambda: model.depth_cascade(views, projs, infer["depth_values"]), repeats,
                                 device)
    mem = (f"peak CUDA memory {torch.cuda.max_memory_allocated(device) / 2**20:.0f} MiB"
           if device.type == "cuda" else f"peak RSS {_maxrss_mib():.0f} MiB")
    print(f"infer  B=1 N=3 64x96 no_grad: median {t_infer:.3f} s (features {t_feat:.3f} s, "
          f"cost-volume stages {t_cascade:.3f} s), {mem}")

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    train = make_batch(5, 128, 160, device)
    with torch.no_grad():
        shapes = {s: o["prob_volume"].shape for s, o in model(train).items()}
    gen = torch.Generator().manual_seed(1)
    coeffs = {s: torch.rand(shape, generator=gen).to(device) for s, shape in shapes.items()}
    model.train()
    t_train = _median_time(lambda: _train_step(model, train, coeffs), repeats, device)
    mem = (f"peak CUDA memory {torch.cuda.max_memory_allocated(device) / 2**20:.0f} MiB"
           if device.type == "cuda" else f"peak RSS {_maxrss_mib():.0f} MiB")
    print(f"train  B=1 N=5 128x160 forward+backward: median {t_train:.3f} s ({repeats} runs), {mem}")


def profile_train_step(rows: int) -> None:
    from torch.profiler import ProfilerActivity, profile

    torch.manual_seed(0)
    model = GCMVSNet().train()
    batch = make_batch(5, 128, 160, torch.device("cpu"))
    with torch.no_grad():
        coeffs = {s: torch.rand_like(o["prob_volume"]) for s, o in model(batch).items()}
    _train_step(model, batch, coeffs)  # warm-up
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        _train_step(model, batch, coeffs)
    print(f"\ntorch.profiler, one CPU training step (B=1 N=5 128x160), top {rows} operators "
          "by self CPU time:")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="GC-MVSNet forward/backward timings")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--profile", action="store_true",
                        help="print a torch.profiler summary of a training step")
    parser.add_argument("--rows", type=int, default=20, help="rows of the profiler table")
    parser.add_argument("--cpu-only", action="store_true",
                        help="skip the CUDA run even when a GPU is present")
    args = parser.parse_args(argv)
    run(torch.device("cpu"), args.repeats)
    if torch.cuda.is_available() and not args.cpu_only:
        run(torch.device("cuda"), max(args.repeats, 10))
    if args.profile:
        profile_train_step(args.rows)


if __name__ == "__main__":
    main()
