"""One prepared GPU check (``make gpu-check``): the CUDA tests, then the model, GC, deformable-conv, inference
and fusion benchmarks on one CUDA device, summarised in one JSON file.

Run ``python -m benchmarks.gpu_check [--reference GC-MVSNET_CHECKOUT] [--out outputs/gpu_check.json]``
(about 5 minutes on one GPU). Sections, each in its own ``try`` so that one failure still leaves the others
and its error in the JSON:

- ``tests``: ``pytest -k cuda`` over the test files with CUDA tests (every CUDA-vs-CPU test); with CUDA
  present a skipped one is a failure (it would mean the CUDA path silently did not run);
- ``train``: forward + backward of GC-MVSNet, B = 1, N = 5, 512×640 (the DTU training size), and the same
  step of the reference network built from ``--reference`` on the same device;
- ``gc``: the GC penalty of a training step (B = 1, M = 8, the three stages to 512×640) and its share of the
  step (penalty / (network step + penalty));
- ``deform_conv``: forward + backward of gcmvs's gather implementation against torchvision's kernel;
- ``inference``: ``no_grad`` forward at the DTU test setting (864×1152, N = 5) in float32 and under bfloat16
  autocast: seconds per view, peak memory, and how the bf16 result agrees with fp32 (percentiles of the
  final depth difference in units of the final depth interval, share of pixels with the same
  winner-take-all hypothesis per stage);
- ``fusion``: normal and dynamic fusion of a 49-view 512×640 scan (:func:`plane_scan`) on the device.

``--device cpu --quick`` runs the same code at tiny sizes (seconds): a dry run that a test keeps working.
Without CUDA and without ``--device cpu`` it stops with a one-line message and writes nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import torch
import torchvision

from benchmarks import bench_deform_conv, bench_gc
from benchmarks.bench_model import _train_step, make_batch
from gcmvs.atomic import atomic_write
from gcmvs.data.io import Camera, write_cam, write_image, write_pair, write_pfm
from gcmvs.geometry import scale_intrinsics
from gcmvs.models import GCMVSNet
from gcmvs.ops import deform_conv2d_gather

ROOT = Path(__file__).resolve().parents[1]
# (full, quick) sizes of each section
SIZES = {
    "train": ({"views": 5, "height": 512, "width": 640}, {"views": 2, "height": 32, "width": 64}),
    "inference": ({"views": 5, "height": 864, "width": 1152}, {"views": 2, "height": 32, "width": 64}),
    "gc": ({"batch": 1, "sources": 8}, {"batch": 1, "sources": 2}),
    "deform_conv": ({"shape": bench_deform_conv.SHAPE}, {"shape": (1, 32, 32, 40)}),
    "fusion": ({"views": 49, "step": 1}, {"views": 8, "step": 4}),  # 512x640 / step
}
PERCENTILES = (50, 90, 99, 100)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, device: torch.device, args: argparse.Namespace, repeats: int | None = None) -> dict:
    """Median and minimum seconds of ``repeats`` (default ``args.repeats``) synchronised calls, after one
    warm-up unless ``args.quick``."""
    repeats = repeats or args.repeats
    if not args.quick:
        fn()
    times = []
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - start)
    return {"median_s": statistics.median(times), "min_s": min(times), "repeats": repeats}


def _peak_mib(device: torch.device) -> float | None:
    return torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None


def _reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)


# ------------------------------------------------------------------------------------------------------------
# sections: each takes (device, quick, args) and returns a JSON-able dict


def cuda_test_files() -> list[str]:
    """The test files with CUDA tests (they skip on ``torch.cuda.is_available()``), relative to the root."""
    return [
        str(p.relative_to(ROOT))
        for p in sorted((ROOT / "tests").glob("test_*.py"))
        if "torch.cuda.is_available()" in p.read_text()
    ]


def check_tests(device: torch.device, quick: bool, args: argparse.Namespace) -> dict:
    """``pytest -k cuda`` in a subprocess; the outcome of every selected test from its JUnit XML."""
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "junit.xml"
        # a file that cannot be imported (a package missing on a GPU image) is an error; the others still run
        command = [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            f"--junitxml={report}",
            "--continue-on-collection-errors",
            *args.pytest_args,
        ]
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
        cases = ET.parse(report).getroot().iter("testcase") if report.is_file() else []
        outcomes = {}
        for case in cases:
            name = f"{case.get('classname')}::{case.get('name')}"
            kinds = [child.tag for child in case if child.tag in ("failure", "error", "skipped")]
            outcomes[name] = kinds[0] if kinds else "passed"
    counts = {
        kind: sum(v == kind for v in outcomes.values()) for kind in ("passed", "failure", "error", "skipped")
    }
    result = {
        "command": " ".join(["python -m pytest", *args.pytest_args]),
        "returncode": done.returncode,
        "counts": counts,
        "not_passed": {k: v for k, v in outcomes.items() if v != "passed"},
        "tail": done.stdout[-3000:],
    }
    if not outcomes:
        raise RuntimeError(
            f"pytest reported no test (exit {done.returncode}): {done.stdout[-500:]}{done.stderr[-500:]}"
        )
    if device.type == "cuda" and counts["skipped"]:
        raise RuntimeError(
            f"{counts['skipped']} CUDA test(s) skipped although CUDA is present: "
            f"{[k for k, v in outcomes.items() if v == 'skipped']}"
        )
    if counts["failure"] or counts["error"]:
        raise RuntimeError(
            f"{counts['failure']} failed, {counts['error']} errors: "
            f"{[k for k, v in outcomes.items() if v in ('failure', 'error')]}"
        )
    return result


def _stand_in_coeffs(model: torch.nn.Module, batch: dict) -> dict:
    """Random coefficients of the stand-in loss Σ prob · c (the benchmark's; covers every parameter)."""
    with torch.no_grad():
        shapes = {s: o["prob_volume"].shape for s, o in model(batch).items() if s.startswith("stage")}
    gen = torch.Generator().manual_seed(1)
    return {s: torch.rand(shape, generator=gen).to(batch["imgs"].device) for s, shape in shapes.items()}


def _reference_step(checkout: Path, size: dict, device: torch.device, args: argparse.Namespace) -> dict:
    from benchmarks.compare_reference import build_reference, dtu_like_inputs

    ref = build_reference(checkout, (2.0, 0.8, 0.4), float64=False)  # GCMVSNet()'s ratios.to(device).train()
    inputs = dtu_like_inputs(1, size["views"], size["height"], size["width"], seed=0, mixed_ranges=False)
    inputs = {
        "imgs": inputs["imgs"].to(device),
        "depth_values": inputs["depth_values"].to(device),
        "proj_matrices": {k: v.to(device) for k, v in inputs["proj_matrices"].items()},
    }
    coeffs = _stand_in_coeffs(lambda b: ref(b["imgs"], b["proj_matrices"], b["depth_values"]), inputs)

    def step() -> None:
        ref.zero_grad(set_to_none=True)
        out = ref(inputs["imgs"], inputs["proj_matrices"], inputs["depth_values"])
        sum((out[s]["prob_volume"] * coeffs[s]).sum() for s in coeffs).backward()

    _reset_peak(device)
    return {**timed(step, device, args), "peak_mib": _peak_mib(device)}


def _gcmvs_step(size: dict, device: torch.device, args: argparse.Namespace) -> dict:
    torch.manual_seed(0)
    model = GCMVSNet().to(device)
    batch = make_batch(size["views"], size["height"], size["width"], device)
    coeffs = _stand_in_coeffs(model, batch)
    model.train()
    _reset_peak(device)
    return {**timed(lambda: _train_step(model, batch, coeffs), device, args), "peak_mib": _peak_mib(device)}


def check_train(device: torch.device, quick: bool, args: argparse.Namespace) -> dict:
    size = SIZES["train"][quick]
    result = {"size": size, "gcmvs": _gcmvs_step(size, device, args)}
    if args.reference:
        result["reference"] = _reference_step(args.reference, size, device, args)
        result["reference_over_gcmvs"] = result["reference"]["median_s"] / result["gcmvs"]["median_s"]
    return result


def check_gc(device: torch.device, quick: bool, args: argparse.Namespace, step_s: float | None) -> dict:
    size = SIZES["gc"][quick]
    scene = bench_gc.make_scene(size["batch"], size["sources"])
    stages = {k: statistics.median(v) for k, v in bench_gc.time_stages(scene, device, args.repeats).items()}
    total = sum(stages.values())
    result = {"size": size, "stages_s": stages, "total_s": total}
    if step_s is not None:
        result["share_of_step_pct"] = 100 * total / (step_s + total)
    return result


def check_deform_conv(device: torch.device, quick: bool, args: argparse.Namespace) -> dict:
    b, c, h, w = SIZES["deform_conv"][quick]["shape"]
    x, offset, weight, bias, mask = (t.detach() for t in bench_deform_conv.make_inputs())
    x, offset, mask = (t[:b, :, :h, :w] for t in (x, offset, mask))  # the weight fixes c
    tensors = [t.contiguous().to(device).requires_grad_() for t in (x, offset, weight, bias, mask)]
    result = {"shape": [b, c, h, w]}
    outputs = {}
    # the gather implementation (gcmvs's own, used off CUDA) against torchvision's kernel
    for name, fn in {"gcmvs": deform_conv2d_gather, "torchvision": torchvision.ops.deform_conv2d}.items():
        result[name] = timed(lambda fn=fn: bench_deform_conv.run(fn, tensors, backward=True), device, args)
        outputs[name] = bench_deform_conv.run(fn, tensors, backward=False).detach()
    result["max_abs_diff"] = (outputs["gcmvs"] - outputs["torchvision"]).abs().max().item()
    result["torchvision_over_gcmvs"] = result["torchvision"]["median_s"] / result["gcmvs"]["median_s"]
    return result


def agreement(fp32: dict, bf16: dict) -> dict:
    """How the bf16 outputs agree with the fp32 ones: per stage the share of pixels whose WTA hypothesis (the
    prob volume's argmax) is the same, and percentiles of |Δdepth| of the final stage in units of its depth
    interval (the hypotheses' spacing)."""
    same = {
        s: (fp32[s]["prob_volume"].argmax(1) == bf16[s]["prob_volume"].argmax(1)).double().mean().item()
        for s in fp32
        if s.startswith("stage")
    }
    last = max(same)
    hypos = fp32[last]["depth_values"]
    interval = (hypos[:, 1] - hypos[:, 0]).abs().float()
    diff = ((fp32[last]["depth"] - bf16[last]["depth"].float()).abs() / interval).flatten().double()
    pct = torch.quantile(diff, torch.tensor([p / 100 for p in PERCENTILES], dtype=torch.float64))
    percentiles = dict(zip(map(str, PERCENTILES), pct.tolist(), strict=True))
    return {"wta_same_share": same, f"{last}_abs_depth_diff_intervals_pct": percentiles}


def check_inference(device: torch.device, quick: bool, args: argparse.Namespace) -> dict:
    size = SIZES["inference"][quick]
    torch.manual_seed(0)
    model = GCMVSNet(depth_interval_ratios=(1.6, 0.7, 0.3)).to(device).eval()
    batch = make_batch(size["views"], size["height"], size["width"], device)
    # random weights give near-flat probability volumes, whose argmax flips at the smallest change: the WTA
    # agreement measured here is a lower bound of a trained network's
    result, outputs = {"size": size, "weights": "random"}, {}
    for dtype in (torch.float32, torch.bfloat16):
        name = str(dtype).removeprefix("torch.")

        def forward(dtype=dtype, name=name) -> None:
            with torch.no_grad(), torch.autocast(device.type, dtype=dtype, enabled=dtype != torch.float32):
                out = model(batch)
            outputs[name] = {
                s: {k: out[s][k].float() for k in ("prob_volume", "depth_values", "depth")}
                for s in out
                if s.startswith("stage")
            }

        _reset_peak(device)
        result[name] = {**timed(forward, device, args), "peak_mib": _peak_mib(device)}
    result["bf16_vs_fp32"] = agreement(outputs["float32"], outputs["bfloat16"])
    return result


def plane_scan(folder: Path, views: int, step: int, seed: int = 0) -> Path:
    """A fusion input folder (the layout of :mod:`gcmvs.fusion.scene`) without the synthetic renderer (whose
    open3d a GPU image may lack): :func:`benchmarks.bench_gc.make_scene`'s DTU-like cameras around a slanted
    plane at 512×640 / ``step``, the depths with 0.2 % relative noise and 3 % outliers, a confidence that is
    low on the outliers, each view paired with its 10 nearest."""
    scene = bench_gc.make_scene(1, views - 1, seed)
    K = scale_intrinsics(scene["K"][0], 1 / step).numpy()
    E, depth = scene["E"][0].numpy(), scene["depth"][0, :, ::step, ::step].numpy()
    rng = np.random.default_rng(seed)
    error = rng.normal(0, 0.002, depth.shape)
    outlier = rng.random(depth.shape) < 0.03
    est = np.where(outlier, rng.uniform(depth.min(), depth.max(), depth.shape), depth * (1 + error))
    conf = np.clip(1 - np.abs(error) / 0.006, 0, 1) * np.where(outlier, 0.01, 1)
    image = np.broadcast_to(
        np.linspace(0, 255, depth.shape[-1], dtype=np.uint8)[None, :, None], (*depth.shape[1:], 3)
    )
    centres = np.einsum("vji,vj->vi", E[:, :3, :3], -E[:, :3, 3])  # -R^T t
    gaps = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    for v in range(views):
        write_pfm(folder / "depth_est" / f"{v:08d}.pfm", est[v].astype(np.float32))
        write_pfm(folder / "confidence" / f"{v:08d}.pfm", conf[v].astype(np.float32))
        cam = Camera(E[v], K[v], depth_min=425.0, depth_interval=2.5)  # the range: unused by the fusion
        write_cam(folder / "cams" / f"{v:08d}_cam.txt", cam)
        write_image(folder / "images" / f"{v:08d}.jpg", image)
    nearest = np.argsort(gaps, axis=1)[:, 1:11]
    write_pair(folder / "pair.txt", {v: [(int(u), 1.0) for u in nearest[v]] for v in range(views)})
    return folder


def check_fusion(device: torch.device, quick: bool, args: argparse.Namespace) -> dict:
    """Normal and dynamic fusion (their DTU defaults) of :func:`plane_scan`, each writing its PLY."""
    from gcmvs.fusion import fuse_scene

    size = SIZES["fusion"][quick]
    result, clouds = {"size": size}, []
    with tempfile.TemporaryDirectory() as tmp:
        folder = plane_scan(Path(tmp) / "scan", size["views"], size["step"])
        for method in ("normal", "dynamic"):

            def fuse(method=method, clouds=clouds) -> None:
                clouds.append(fuse_scene(folder, method, device, progress=False))
                clouds[-1].write(Path(tmp) / f"{method}.ply")  # on the host: also waits for the device

            # file-bound (PFM decode, PLY write): a few repeats suffice
            result[method] = {
                **timed(fuse, device, args, min(args.repeats, 3)),
                "points": len(clouds[-1].points),
            }
    return result


# ------------------------------------------------------------------------------------------------------------


def run_sections(device: torch.device, quick: bool, args: argparse.Namespace) -> dict:
    """Every section in turn; a failing one records its error and the next still runs."""
    summary: dict = {}

    def section(name: str, fn) -> None:
        print(f"[gpu-check] {name} ...", flush=True)
        start = time.perf_counter()
        try:
            summary[name] = {"ok": True, **fn()}
        except Exception as err:  # noqa: BLE001 - recorded, the check goes on
            summary[name] = {
                "ok": False,
                "error": f"{type(err).__name__}: {err}",
                "traceback": traceback.format_exc()[-4000:],
            }
            print(f"[gpu-check] {name} FAILED: {type(err).__name__}: {err}", flush=True)
        summary[name]["section_s"] = time.perf_counter() - start
        _reset_peak(device)

    if not args.no_tests:
        section("tests", lambda: check_tests(device, quick, args))
    section("train", lambda: check_train(device, quick, args))
    step = summary["train"].get("gcmvs", {}).get("median_s")  # None when the train section failed
    section("gc", lambda: check_gc(device, quick, args, step))
    section("deform_conv", lambda: check_deform_conv(device, quick, args))
    section("inference", lambda: check_inference(device, quick, args))
    section("fusion", lambda: check_fusion(device, quick, args))
    return summary


def headline(summary: dict) -> dict:
    """The numbers the issue asks for, where their sections succeeded."""

    def get(*keys):
        node = summary
        for key in keys:
            if not isinstance(node, dict) or key not in node:
                return None
            node = node[key]
        return node

    return {
        "train_step_s": get("train", "gcmvs", "median_s"),
        "reference_train_step_s": get("train", "reference", "median_s"),
        "inference_s_per_view": get("inference", "float32", "median_s"),
        "inference_bf16_s_per_view": get("inference", "bfloat16", "median_s"),
        "gc_share_of_step_pct": get("gc", "share_of_step_pct"),
        "bf16_wta_same_share": get("inference", "bf16_vs_fp32", "wta_same_share"),
        "failed_sections": [k for k, v in summary.items() if not v.get("ok", True)],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.gpu_check", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--device", default="cuda", help="torch device (default: cuda)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes: a dry run of the same code")
    parser.add_argument(
        "--reference", type=Path, help="a GC-MVSNet checkout: its training step is timed on the same device"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=ROOT / "outputs" / "gpu_check.json",
        help="the JSON summary (default: %(default)s)",
    )
    parser.add_argument("--repeats", type=int, help="timed runs per case (default 10; 1 with --quick)")
    parser.add_argument("--no-tests", action="store_true", help="skip the pytest section")
    parser.add_argument(
        "--pytest-args",
        type=shlex.split,
        help="what the tests section runs, one string (default: the test files that ask "
        "torch.cuda.is_available(), -k cuda)",
    )
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print(
            "gpu-check: no CUDA device here, nothing checked (a dry run on the CPU: --device cpu --quick)",
            file=sys.stderr,
        )
        return 2
    if args.reference is not None and not (args.reference / "models").is_dir():
        parser.error(f"--reference {args.reference}: not a GC-MVSNet checkout (no models/ folder)")
    args.repeats = args.repeats or (1 if args.quick else 10)
    args.pytest_args = args.pytest_args or [*cuda_test_files(), "-k", "cuda"]
    start = time.perf_counter()
    summary = run_sections(device, args.quick, args)
    record = {
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "torch": torch.__version__,
        "quick": args.quick,
        "load_average": os.getloadavg()[0],
        "total_s": time.perf_counter() - start,
        "headline": headline(summary),
        **summary,
    }
    atomic_write(args.out, (json.dumps(record, indent=2) + "\n").encode())
    print(json.dumps(record["headline"], indent=2))
    print(f"[gpu-check] {args.out} written in {record['total_s']:.0f} s")
    return 1 if record["headline"]["failed_sections"] else 0


if __name__ == "__main__":
    sys.exit(main())
