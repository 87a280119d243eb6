"""Fusibile fusion timing: a 49-view synthetic DTU-like scan at the DTU test resolution (864×1152 depth maps,
every pixel with a depth as a network predicts them: 49 × 48 view pairs of ~1 M pixels each), fused with
``--method fusibile`` and the DTU settings (prob 0.0, disparity 0.09 px, 2 consistent views).

Run ``python -m benchmarks.bench_fusibile [--views 49] [--device cpu|cuda] [--repeats R]``; ``--views 10``
is the quick mode (10 × 9 view pairs, seconds; its own scan, and reading and writing weigh more per pair).
The scan is built once into ``cache/bench/`` (:func:`benchmarks.bench_fusion.build_scan`: ray-cast depth with
0.01 % relative noise, 3 % outliers, random depths off the object). Each run is a fresh process that reads
the files, fuses and writes the PLY; it prints its wall and CPU seconds (user + system, all threads), the CPU
nanoseconds per pixel-view pair (``V·(V − 1)·H·W`` of them), its peak resident memory (and peak CUDA memory)
and the point count, with the load average before and after (the machine may be shared: compare CPU
seconds). Targets: <= 60 s on the CPU, <= 5 s on a GPU, <= 4 GB.

Measured on the 2-core CPU shared with other jobs (load average 8–10), ``python -m benchmarks.bench_fusibile
--repeats 1``: 211 s wall, 98.6 s CPU (42 ns per pair, reading and writing included), 1.83 GiB peak,
37,206,937 points. The previous version, run just after it (beside other jobs of ours): 388 s wall, 113.7 s
CPU, 2.95 GiB, 37,206,910 points (the 27 more points are float32 decisions within rounding of a threshold).
Fusing four reference views the same way (two threads, one view each), old and new interleaved: 38.8 against
51.8 ns per pair; one view on one thread: 35 against 66 ns. Of the 35 ns the bilinear ``grid_sample``
lookup is ~16; the rest is a projection product, a dozen in-place element-wise passes and the product that
sums the points. The 60 s target needs an idle machine and still ~20 % less CPU than this: not reached.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from benchmarks.bench_fusion import build_scan
from gcmvs.fusion import FUSIBILE_DEFAULTS, fuse_scene

HEIGHT, WIDTH, NOISE = 864, 1152, 1e-4


def fuse_once(folder: Path, out: Path, device: str) -> dict:
    """One timed fusion in this process: wall and CPU seconds, peak memory, points."""
    wall, cpu = time.perf_counter(), time.process_time()
    cloud = fuse_scene(folder, "fusibile", device, progress=False, **FUSIBILE_DEFAULTS["dtu"])
    cloud.write(out)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    peak_cuda = torch.cuda.max_memory_allocated() / 2**30 if torch.device(device).type == "cuda" else None
    return {
        "wall": wall,
        "cpu": cpu,
        "rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "cuda_gib": peak_cuda,
        "points": len(cloud.points),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=49, help="views of the scan (default: 49)")
    parser.add_argument("--device", default="cpu", help="device of the fusion (default: cpu)")
    parser.add_argument("--repeats", type=int, default=1, help="timed runs, each a fresh process (default 1)")
    parser.add_argument("--child", nargs=2, type=Path, help=argparse.SUPPRESS)  # internal: SCAN OUT, one run
    args = parser.parse_args()
    if args.child is not None:
        print(json.dumps(fuse_once(*args.child, args.device)))
        return

    folder = build_scan(args.views, height=HEIGHT, width=WIDTH, noise=NOISE, background=True)
    print(
        f"scan: {folder.relative_to(folder.parents[2])} ({args.views} views, {HEIGHT}x{WIDTH}, all pixels "
        f"with depth); fusibile on {args.device}, {torch.get_num_threads()} torch threads; DTU settings "
        f"{FUSIBILE_DEFAULTS['dtu']}"
    )
    for i in range(args.repeats):
        load = os.getloadavg()[0]
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [
                sys.executable,
                "-m",
                "benchmarks.bench_fusibile",
                "--device",
                args.device,
                "--child",
                str(folder),
                str(Path(tmp) / "fusibile.ply"),
            ]
            result = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
        cuda = f", peak CUDA {result['cuda_gib']:.2f} GiB" if result["cuda_gib"] is not None else ""
        pairs = args.views * (args.views - 1) * HEIGHT * WIDTH
        print(
            f"run {i + 1}: {result['wall']:6.1f} s wall {result['cpu']:6.1f} s CPU "
            f"({result['cpu'] / pairs * 1e9:.1f} ns per pixel-view pair), peak RSS "
            f"{result['rss_gib']:.2f} GiB{cuda}, {result['points']} points; load average {load:.1f} "
            f"before, {os.getloadavg()[0]:.1f} after",
            flush=True,
        )


if __name__ == "__main__":
    main()
