"""Deformable convolution on the CPU: ``gcmvs.ops.deform_conv2d`` vs ``torchvision.ops.deform_conv2d``.

Run ``python -m benchmarks.bench_deform_conv [--repeats N] [--tv-repeats N] [--threads N]``. Case: input
5×32×128×160, kernel 3, padding 1, 32 output channels with bias, offsets ~ N(0, 2), mask = sigmoid(N(0, 1));
every tensor requires grad. Prints the median wall time of forward+backward and of a no-grad forward for both
implementations (torch's thread count from the environment unless ``--threads``), their ratio, the largest
output difference, and the peak-memory growth of one forward+backward (max RSS of a fresh process).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import torch
import torchvision

from gcmvs.ops import deform_conv2d

SHAPE = (5, 32, 128, 160)  # B, Cin, H, W
COUT, KERNEL, PADDING = 32, 3, 1
# on CPU tensors gcmvs.ops.deform_conv2d runs deform_conv2d_gather
IMPLEMENTATIONS = {"gcmvs": deform_conv2d, "torchvision": torchvision.ops.deform_conv2d}


def make_inputs(seed: int = 0) -> list[torch.Tensor]:
    """input, offset, weight, bias, mask (all requiring grad)."""
    g = torch.Generator().manual_seed(seed)
    b, cin, h, w = SHAPE
    k2 = KERNEL * KERNEL
    tensors = [
        torch.randn(b, cin, h, w, generator=g),
        2 * torch.randn(b, 2 * k2, h, w, generator=g),
        torch.randn(COUT, cin, KERNEL, KERNEL, generator=g) / (cin * k2) ** 0.5,
        torch.randn(COUT, generator=g),
        torch.randn(b, k2, h, w, generator=g).sigmoid(),
    ]
    return [t.requires_grad_() for t in tensors]


def run(fn, tensors: list[torch.Tensor], backward: bool) -> torch.Tensor:
    x, offset, weight, bias, mask = tensors
    out = fn(x, offset, weight, bias, padding=PADDING, mask=mask)
    if backward:
        for t in tensors:
            t.grad = None
        out.backward(torch.ones_like(out))
    return out


def median_time(fn, tensors: list[torch.Tensor], backward: bool, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        with torch.set_grad_enabled(backward):
            run(fn, tensors, backward)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def peak_growth_mib(name: str) -> float:
    """Max-RSS growth (MiB) of one forward+backward in a fresh interpreter, so the two do not mask each other.

    Linux keeps a process's max RSS across exec, so call this before the parent has grown past a fresh
    interpreter's baseline (i.e. before any timing run)."""
    code = (
        f"import resource, benchmarks.bench_deform_conv as b; t = b.make_inputs(); "
        f"r0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; "
        f"b.run(b.IMPLEMENTATIONS[{name!r}], t, True); "
        f"print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - r0) / 1024)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(done.stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed runs of gcmvs (median)")
    parser.add_argument("--tv-repeats", type=int, default=2, help="timed runs of torchvision (seconds each)")
    parser.add_argument("--threads", type=int, help="torch.set_num_threads (default: the environment's)")
    parser.add_argument("--no-memory", action="store_true", help="skip the peak-memory subprocesses")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(
        f"deform_conv2d CPU ({torch.get_num_threads()} threads), input {'×'.join(map(str, SHAPE))}, "
        f"k{KERNEL} p{PADDING}, Cout {COUT}, mask+bias, all inputs requiring grad",
        flush=True,
    )
    if not args.no_memory:
        growth = {name: peak_growth_mib(name) for name in IMPLEMENTATIONS}
        print(
            "  peak RSS growth of one forward+backward: "
            + ", ".join(f"{name} {mib:.0f} MiB" for name, mib in growth.items()),
            flush=True,
        )

    tensors = make_inputs()

    ours = run(deform_conv2d, tensors, backward=False).detach()  # warm-up
    ref = run(torchvision.ops.deform_conv2d, tensors, backward=False).detach()
    print(
        f"  max |gcmvs - torchvision| output: {(ours - ref).abs().max().item():.2e} "
        f"(output max {ref.abs().max().item():.1f})"
    )

    repeats = {"gcmvs": args.repeats, "torchvision": args.tv_repeats}
    rows = {}
    for name, fn in IMPLEMENTATIONS.items():
        rows[name] = tuple(median_time(fn, tensors, backward, repeats[name]) for backward in (True, False))
        print(
            f"  {name:12s} forward+backward {rows[name][0] * 1e3:8.1f} ms   forward (no grad) "
            f"{rows[name][1] * 1e3:8.1f} ms   (median of {repeats[name]})",
            flush=True,
        )
    (ob, of), (tb, tf) = rows["gcmvs"], rows["torchvision"]
    print(f"  speed-up: forward+backward {tb / ob:.1f}×, forward {tf / of:.1f}×")


if __name__ == "__main__":
    main()
