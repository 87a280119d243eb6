"""DTU loading speed of one DataLoader worker at the real scale: ``DTUTrainDataset[i]`` on one CPU core.

Run ``python -m benchmarks.bench_loading [--samples N] [--warmup N] [--net N] [--gc M]``. One synthetic DTU
scan at s = 1 (640×512 images, 1600×1200 raw ground truth; 12 views, so that every reference has the 8
sources of N = 5, M = 8) is generated once into ``cache/bench/`` and reused. ``torch`` and OpenCV are limited
to one thread, as in a DataLoader worker; the files sit in the page cache after the warm-up, so this measures
the CPU cost of a sample (decoding N images, reading and cropping M + 1 PFMs and one mask), not the disk.
Prints samples/s and the time of each part of a sample. Target: >= 5 samples/s per worker.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import cv2
import torch

from gcmvs.data.cache import ensure_synthetic
from gcmvs.data.datasets import DTUTrainDataset, crop_raw_depth
from gcmvs.data.io import read_depth, read_gray, read_image

CACHE = Path(__file__).resolve().parents[1] / "cache" / "bench"
HEIGHT, WIDTH, VIEWS = 512, 640, 12


def _seconds(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=20, help="timed samples (default: 20)")
    parser.add_argument("--warmup", type=int, default=3, help="untimed samples first (default: 3)")
    parser.add_argument("--net", type=int, default=5, help="N, network views (default: 5)")
    parser.add_argument("--gc", type=int, default=8, help="M, GC source views (default: 8)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)

    root = ensure_synthetic(
        CACHE, "dtu", scenes=1, views=VIEWS, height=HEIGHT, width=WIDTH, seed=0, progress=True, log=print
    )
    ds = DTUTrainDataset(root, [1], num_views_net=args.net, num_gc_views=args.gc, lights=[3])
    for i in range(args.warmup):
        ds[i % len(ds)]
    t0 = time.perf_counter()
    for i in range(args.samples):
        ds[i % len(ds)]
    per_sample = (time.perf_counter() - t0) / args.samples
    print(
        f"DTUTrainDataset {WIDTH}x{HEIGHT}, N={args.net}, M={args.gc}, 1 thread: {1 / per_sample:.2f} "
        f"samples/s ({per_sample * 1e3:.0f} ms per sample over {args.samples}; target >= 5 samples/s "
        f"per worker)"
    )

    scan, gt = root / "Rectified" / "scan1_train", root / "Depths_raw" / "scan1"
    raw = read_depth(gt / "depth_map_0000.pfm")
    parts = {
        f"{args.net} images (decode)": args.net
        * _seconds(lambda: read_image(scan / "rect_001_3_r5000.png"), 10),
        f"{args.gc + 1} depth maps (read, check)": (args.gc + 1)
        * _seconds(lambda: read_depth(gt / "depth_map_0000.pfm"), 10),
        f"{args.gc + 1} depth crops": (args.gc + 1)
        * _seconds(lambda: crop_raw_depth(raw, (HEIGHT, WIDTH)), 10),
        "1 mask (decode, crop)": _seconds(
            lambda: crop_raw_depth(read_gray(gt / "depth_visual_0000.png"), (HEIGHT, WIDTH)), 10
        ),
    }
    rest = max(per_sample - sum(parts.values()), 0.0)
    print(
        "  parts of a sample (medians, ms): "
        + ", ".join(f"{k} {v * 1e3:.0f}" for k, v in parts.items())
        + f"; rest (tensors, stages) {rest * 1e3:.0f}"
    )


if __name__ == "__main__":
    main()
