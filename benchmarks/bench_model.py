"""GC-MVSNet network timing, side by side with the reference implementation (vkvats/GC-MVSNet).

Run ``python -m benchmarks.bench_model [--reference-repo PATH] [--repeats N] [--profile]``. Cases:

- train: forward + backward of the full network, B=1, N=5 views, 128×160 (a stand-in loss: a random linear
  function of the three probability volumes, so the backward covers every parameter);
- infer: ``no_grad`` forward in eval mode, B=1, N=3, 64×96.

With ``--reference-repo`` (a checkout whose ``models`` package imports, with ``einops`` on the Python path)
the reference network is built with random weights, gcmvs gets the same weights, both get the same inputs
(:func:`benchmarks.compare_reference.dtu_like_inputs`) and the same loss, and the two run in turns
(:mod:`benchmarks.timing`): per case, the best wall and CPU seconds of each and the ratio reference / gcmvs.
Also prints the split of gcmvs's inference between features (FPN + FMT) and the cost-volume stages, the
peak resident memory of the process (a process-wide peak, so it only grows from case to case), and with
``--profile`` a ``torch.profiler`` table of the operators that take the most time in one gcmvs training step.
"""

from __future__ import annotations

import argparse
import resource
from pathlib import Path

import numpy as np
import torch

from benchmarks.compare_reference import build_reference, dtu_like_cameras, dtu_like_inputs
from benchmarks.timing import interleaved_best, load_average, print_side_by_side
from gcmvs.geometry import STAGE_SCALES, STAGES, projection_matrix, scale_intrinsics
from gcmvs.models import GCMVSNet
from gcmvs.models.reference import reference_key_map

TRAIN = (5, 128, 160)  # N, H, W
INFER = (3, 64, 96)
RATIOS = (2.0, 0.8, 0.4)


def make_batch(views: int, height: int, width: int, device: torch.device, seed: int = 0) -> dict:
    """A gcmvs training batch (B = 1): random images, :func:`dtu_like_cameras`, DTU's 192 hypotheses."""
    gen = torch.Generator().manual_seed(seed)
    k, e = dtu_like_cameras(1, views, height, width)
    dv = np.arange(425.0, 425.0 + 2.65 * 192, 2.65, dtype=np.float32)[None, :192]
    batch = {
        "imgs": torch.rand(1, views, 3, height, width, generator=gen),
        "intrinsics": k,
        "extrinsics": e,
        "depth_values": torch.from_numpy(dv),
    }
    return {key: v.to(device) for key, v in batch.items()}


def reference_inputs(views: int, height: int, width: int, device: torch.device, seed: int = 0) -> dict:
    """The reference's inputs for the batch of :func:`make_batch` (same images, cameras and hypotheses)."""
    inputs = dtu_like_inputs(1, views, height, width, seed, mixed_ranges=False)
    return {
        "imgs": inputs["imgs"].to(device),
        "depth_values": inputs["depth_values"].to(device),
        "proj_matrices": {k: v.to(device) for k, v in inputs["proj_matrices"].items()},
    }


class ReferenceNet(torch.nn.Module):
    """The reference network called with one dict, as gcmvs's: ``forward(reference_inputs(...))``."""

    def __init__(self, net: torch.nn.Module):
        super().__init__()
        self.net = net

    def forward(self, inputs: dict) -> dict:
        return self.net(**inputs)


def _train_step(model: torch.nn.Module, batch: dict, coeffs: dict) -> None:
    model.zero_grad(set_to_none=True)
    out = model(batch)
    sum((out[s]["prob_volume"] * coeffs[s]).sum() for s in STAGES).backward()


def _maxrss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _memory(device: torch.device) -> str:
    if device.type == "cuda":
        return f"peak CUDA memory {torch.cuda.max_memory_allocated(device) / 2**20:.0f} MiB"
    return f"peak RSS {_maxrss_mib():.0f} MiB"


def _networks(reference_repo: Path | None, device: torch.device) -> dict[str, tuple[torch.nn.Module, object]]:
    """``{name: (model, inputs(views, height, width, seed))}``: gcmvs and, given a checkout, the reference
    with the same weights."""
    torch.manual_seed(0)
    ours = GCMVSNet(depth_interval_ratios=RATIOS)
    nets = {"gcmvs": (ours, make_batch)}
    if reference_repo is not None:
        ref = build_reference(reference_repo, RATIOS, float64=False)
        to_ours = {v: k for k, v in reference_key_map(ours).items()}
        ours.load_state_dict({to_ours[k]: v for k, v in ref.state_dict().items()})
        nets["reference"] = (ReferenceNet(ref), reference_inputs)
    for model, _ in nets.values():
        model.to(device)
    return nets


def _coefficients(model: torch.nn.Module, batch: dict, seed: int = 1) -> dict[str, torch.Tensor]:
    """Random coefficients of the stand-in loss, one per probability-volume element."""
    with torch.no_grad():
        out = model(batch)
    gen = torch.Generator().manual_seed(seed)
    return {
        s: torch.rand(out[s]["prob_volume"].shape, generator=gen).to(out[s]["prob_volume"]) for s in STAGES
    }


def run(device: torch.device, repeats: int, reference_repo: Path | None = None) -> None:
    nets = _networks(reference_repo, device)
    label = "cpu" if device.type == "cpu" else torch.cuda.get_device_name(device)
    threads = f", {torch.get_num_threads()} threads" if device.type == "cpu" else ""
    print(f"device: {label}{threads}; {load_average()} at the start", flush=True)

    # Inference first: the process-wide RSS peak printed after it is its own (maxrss only grows).
    n, h, w = INFER
    infer = {name: (model.eval(), inputs(n, h, w, device, 1)) for name, (model, inputs) in nets.items()}
    with torch.no_grad():
        best = interleaved_best({name: (lambda m=m, x=x: m(x)) for name, (m, x) in infer.items()}, repeats)
        print_side_by_side(f"infer  B=1 N={n} {h}x{w} no_grad", best)
        ours, batch = infer["gcmvs"]
        projs = [
            projection_matrix(scale_intrinsics(batch["intrinsics"], 1.0 / s), batch["extrinsics"])
            for s in STAGE_SCALES
        ]
        views = ours.features(batch["imgs"])
        split = interleaved_best(
            {
                "features": lambda: ours.features(batch["imgs"]),
                "stages": lambda: ours.depth_cascade(views, projs, batch["depth_values"]),
            },
            repeats,
        )
    print(
        f"  gcmvs split: features {split['features'][0]:.3f} s, cost-volume stages "
        f"{split['stages'][0]:.3f} s (wall); {_memory(device)}",
        flush=True,
    )

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    n, h, w = TRAIN
    train = {name: (model, inputs(n, h, w, device, 0)) for name, (model, inputs) in nets.items()}
    coeffs = _coefficients(*train["gcmvs"])
    for model, _ in train.values():
        model.train()
    steps = {name: (lambda m=m, x=x: _train_step(m, x, coeffs)) for name, (m, x) in train.items()}
    best = interleaved_best(steps, repeats)
    print_side_by_side(f"train  B=1 N={n} {h}x{w} forward+backward", best)
    print(f"  {_memory(device)}; {load_average()} at the end", flush=True)


def profile_train_step(rows: int) -> None:
    from torch.profiler import ProfilerActivity, profile

    torch.manual_seed(0)
    model = GCMVSNet(depth_interval_ratios=RATIOS)
    n, h, w = TRAIN
    batch = make_batch(n, h, w, torch.device("cpu"))
    coeffs = _coefficients(model, batch)
    model.train()
    _train_step(model, batch, coeffs)  # warm-up
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        _train_step(model, batch, coeffs)
    print(
        f"\ntorch.profiler, one CPU training step (B=1 N={n} {h}x{w}), top {rows} operators by self CPU time:"
    )
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="GC-MVSNet forward/backward timings, gcmvs vs the reference")
    parser.add_argument(
        "--reference-repo",
        type=Path,
        default=None,
        help="checkout of vkvats/GC-MVSNet to time side by side (its models package and einops importable)",
    )
    parser.add_argument("--repeats", type=int, default=3, help="rounds; the best of them is printed")
    parser.add_argument(
        "--profile", action="store_true", help="print a torch.profiler summary of a gcmvs training step"
    )
    parser.add_argument("--rows", type=int, default=20, help="rows of the profiler table")
    parser.add_argument(
        "--cpu-only", action="store_true", help="skip the CUDA run even when a GPU is present"
    )
    args = parser.parse_args(argv)
    run(torch.device("cpu"), args.repeats, args.reference_repo)
    if torch.cuda.is_available() and not args.cpu_only:
        run(torch.device("cuda"), max(args.repeats, 10), args.reference_repo)
    if args.profile:
        profile_train_step(args.rows)


if __name__ == "__main__":
    main()
