"""Test-time inference cost per view: GC-MVSNet at the DTU test setting (864x1152 input, N = 5 views,
48/32/8 planes, depth-interval ratios 1.6/0.7/0.3), fp32, ``no_grad``, on the CPU (and on CUDA when present),
optionally side by side with the reference implementation (vkvats/GC-MVSNet).

Run ``python -m benchmarks.bench_inference [--reference-repo PATH] [--repeats N] [--height H --width W]``.

``--scene V`` measures instead what ``python -m gcmvs.test`` costs per view on a whole scan: a synthetic
DTU-test-layout scan of V views (1600x1200 images, generated once under ``cache/bench``) through
:func:`gcmvs.inference.infer_views` at 864x1152, once with the default feature-pyramid cache and once
without (``feature_cache_mb=0``), each in a fresh process: wall seconds per view (files written included),
the pyramids computed and the peak RSS. ``--plan V`` counts only the pyramids a V-view scan's inference
computes per view with 6-24 kept, in the dataset's order and in the reuse order (no network).
Random weights and images (the cost does not depend on them). Each side runs in a fresh process of its own
(one after the other, ``--repeats`` rounds of the two, taking turns), so that each peak resident memory is
its own; prints per side the best wall and CPU seconds per view and the peak RSS, and the ratios
reference / gcmvs. The reference (its ``models`` package and ``einops`` importable) gets the same weights
and inputs (:func:`benchmarks.bench_model.reference_inputs`).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import torch

from benchmarks.bench_model import ReferenceNet, make_batch, reference_inputs
from benchmarks.compare_reference import build_reference
from benchmarks.timing import load_average, print_side_by_side
from gcmvs.models import GCMVSNet
from gcmvs.models.reference import reference_key_map

TEST_RATIOS = (1.6, 0.7, 0.3)  # the reference's DTU test script
VIEWS = 5


def _model(side: str, reference_repo: str | None) -> tuple[torch.nn.Module, object]:
    """(model in eval mode, inputs(views, height, width, device)) of one side, the same weights on both."""
    torch.manual_seed(0)
    ours = GCMVSNet(depth_interval_ratios=TEST_RATIOS)
    if reference_repo is None:
        return ours.eval(), make_batch
    ref = build_reference(Path(reference_repo), TEST_RATIOS, float64=False)
    if side == "reference":
        return ReferenceNet(ref).eval(), reference_inputs
    to_ours = {v: k for k, v in reference_key_map(ours).items()}
    ours.load_state_dict({to_ours[k]: v for k, v in ref.state_dict().items()})
    return ours.eval(), make_batch


def measure(side: str, device: torch.device, height: int, width: int, reference_repo: str | None) -> dict:
    """One warm-up and one timed forward of ``side`` in this process: wall and CPU seconds, peak memory."""
    model, inputs = _model(side, reference_repo)
    model.to(device)
    batch = inputs(VIEWS, height, width, device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    with torch.no_grad():
        model(batch)
        sync()
        wall, cpu = time.perf_counter(), time.process_time()
        model(batch)
        sync()
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    peak = {"rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}
    if device.type == "cuda":
        peak["cuda_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
    return {"wall": wall, "cpu": cpu, **peak}


def _in_subprocess(side: str, device: str, height: int, width: int, reference_repo: str | None) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "benchmarks.bench_inference",
        "--measure",
        side,
        "--device",
        device,
        "--height",
        str(height),
        "--width",
        str(width),
    ]
    if reference_repo is not None:
        cmd += ["--reference-repo", reference_repo]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(f"{side} inference failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure_scene(views: int, cache_mb: float, device: torch.device) -> dict:
    """``infer_views`` over the V-view synthetic scan (see the module docstring) with ``cache_mb``."""
    import logging
    import tempfile

    from gcmvs.data.cache import ensure_synthetic
    from gcmvs.data.testsets import MVSTestDataset
    from gcmvs.inference import infer_views

    root = ensure_synthetic(Path("cache/bench"), fmt="dtu_test", scenes=1, views=views, height=512, width=640)
    dataset = MVSTestDataset(root, ["scan1"], num_views=VIEWS, max_size=(864, 1152))
    model, _ = _model("gcmvs", None)
    model.to(device)
    messages: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda record: messages.append(record.getMessage())
    logging.getLogger("gcmvs.inference").addHandler(handler)
    logging.getLogger("gcmvs.inference").setLevel(logging.INFO)
    with tempfile.TemporaryDirectory() as out:
        wall, cpu = time.perf_counter(), time.process_time()
        infer_views(model, dataset, out, device, progress=False, feature_cache_mb=cache_mb)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    computed = next(int(m.split()[2]) for m in messages if m.startswith("feature pyramids"))
    return {
        "wall": wall / views,
        "cpu": cpu / views,
        "computed": computed,
        "rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
    }


def plan_counts(views: int, kept: tuple[int, ...] = (6, 9, 12, 18, 24)) -> None:
    """Pyramids computed per view for a V-view synthetic DTU-layout scan's windows (N = 5) when K fit in
    the cache, in the dataset's order and in :func:`~gcmvs.inference.reuse_order` (no network: a stand-in
    pyramid of one byte-sized unit)."""
    from gcmvs.data.cache import ensure_synthetic
    from gcmvs.data.testsets import MVSTestDataset
    from gcmvs.inference import PyramidCache, reuse_order

    root = ensure_synthetic(Path("cache/bench"), fmt="dtu_test", scenes=1, views=views, height=128, width=160)
    samples = MVSTestDataset(root, ["scan1"], num_views=VIEWS).samples

    class Unit:
        def pyramids(self, imgs):
            return [{"stage1": torch.zeros(1, dtype=torch.uint8)}]

    print(f"pyramids computed per view, {views}-view synthetic DTU-layout scan, N = {VIEWS}:")
    for k in kept:
        counts = []
        for order in (list(range(len(samples))), reuse_order(samples, range(len(samples)))):
            keys = [(samples[i][0], v) for i in order for v in (samples[i][1], *samples[i][2])]
            cache = PyramidCache(Unit(), keys, max_bytes=k)
            for key in keys:
                cache(torch.zeros(1, 1, 1, 1, 1), [[key]])
            counts.append(cache.computed / len(samples))
        print(f"  {k:3d} kept: dataset order {counts[0]:.2f}, reuse order {counts[1]:.2f}")


def scene_main(views: int, device: str) -> None:
    """Both settings, each in a fresh process, and the ratio."""
    print(f"{device}: {load_average()} at the start", flush=True)
    runs = {}
    for label, cache_mb in (("no pyramid cache", 0), ("pyramid cache (default)", 1024)):
        cmd = [sys.executable, "-m", "benchmarks.bench_inference", "--measure-scene", str(cache_mb)]
        cmd += ["--scene", str(views), "--device", device]
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode:
            raise SystemExit(f"scene inference ({label}) failed:\n{out.stderr[-2000:]}")
        runs[label] = json.loads(out.stdout.strip().splitlines()[-1])
        r = runs[label]
        print(
            f"  {label:<24} {r['wall']:7.2f} s/view wall ({r['cpu']:.2f} s CPU), {r['computed']} pyramids "
            f"for {views} views ({VIEWS} images each), peak RSS {r['rss_gib']:.2f} GiB",
            flush=True,
        )
    ratio = runs["no pyramid cache"]["wall"] / runs["pyramid cache (default)"]["wall"]
    print(f"  {device} scene inference at 864x1152, N={VIEWS}: {ratio:.2f}x faster per view with the cache")
    print(f"  {load_average()} at the end", flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference-repo", default=None, help="checkout of vkvats/GC-MVSNet to run beside")
    parser.add_argument("--repeats", type=int, default=2, help="rounds; the best of them is printed")
    parser.add_argument("--height", type=int, default=864)
    parser.add_argument("--width", type=int, default=1152)
    parser.add_argument("--device", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--measure", choices=("gcmvs", "reference"), default=None, help=argparse.SUPPRESS)
    parser.add_argument("--scene", type=int, default=None, metavar="V", help="per view over a V-view scan")
    parser.add_argument("--measure-scene", type=float, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--plan", type=int, default=None, metavar="V", help="pyramid reuse on a V-view scan")
    args = parser.parse_args(argv)
    if args.plan is not None:
        plan_counts(args.plan)
        return
    if args.measure_scene is not None:  # the child process of one scene setting
        print(json.dumps(measure_scene(args.scene, args.measure_scene, torch.device(args.device))))
        return
    if args.scene is not None:
        for device in ["cpu"] + (["cuda"] if torch.cuda.is_available() else []):
            scene_main(args.scene, device)
        return
    if args.measure is not None:  # the child process of one side
        print(
            json.dumps(
                measure(args.measure, torch.device(args.device), args.height, args.width, args.reference_repo)
            )
        )
        return
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    sides = ["gcmvs"] + (["reference"] if args.reference_repo is not None else [])
    for device in devices:
        print(f"{device}: {load_average()} at the start", flush=True)
        runs: dict[str, list[dict]] = {side: [] for side in sides}
        for _ in range(args.repeats):
            for side in sides:
                runs[side].append(_in_subprocess(side, device, args.height, args.width, args.reference_repo))
        best = {side: (min(r["wall"] for r in rs), min(r["cpu"] for r in rs)) for side, rs in runs.items()}
        print_side_by_side(
            f"{device} inference per view at {args.height}x{args.width}, N={VIEWS}, "
            f"{torch.get_num_threads()} threads",
            best,
        )
        for side, rs in runs.items():
            extra = f", peak CUDA memory {max(r['cuda_gib'] for r in rs):.2f} GiB" if device == "cuda" else ""
            print(f"  {side}: peak RSS {max(r['rss_gib'] for r in rs):.2f} GiB{extra}")
        print(f"  {load_average()} at the end", flush=True)


if __name__ == "__main__":
    main()
