"""GC penalty timing: B=3, M=8, the three DTU training stages (128×160, 256×320, 512×640), side by side with
the reference implementation (vkvats/GC-MVSNet).

Run ``python -m benchmarks.bench_gc [--reference-repo PATH] [--repeats N]``. Prints the median (and minimum)
wall time per stage and their sum, on the CPU with torch's thread count as set by the environment, and on
CUDA (synchronised) when a GPU is present. With ``--reference-repo`` (a checkout whose ``models.geo_weights``
imports) the reference's ``GeometricWeights`` (paper mode, range [1, 2], run on the CPU as
:mod:`benchmarks.compare_reference_gc` runs it) and :func:`gcmvs.consistency.gc_penalty` get the same
inputs and run in turns (:mod:`benchmarks.timing`); per stage and in total it prints the best wall and CPU
seconds of each, the ratio reference / gcmvs, and the share of pixels where the two penalties agree.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import torch

from benchmarks import compare_reference_gc as ref_gc
from benchmarks.timing import interleaved_best, load_average, print_side_by_side
from gcmvs.consistency import gc_penalty
from gcmvs.geometry import pixel_grid, scale_intrinsics

STAGES = {
    "stage1": ((128, 160), 1.0, 0.01),
    "stage2": ((256, 320), 0.5, 0.005),
    "stage3": ((512, 640), 0.25, 0.0025),
}


def _look_at(centre: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    z = torch.nn.functional.normalize(target - centre, dim=-1)
    x = torch.nn.functional.normalize(
        torch.linalg.cross(torch.tensor([0.0, -1.0, 0.0]).expand_as(z), z), dim=-1
    )
    R = torch.stack((x, torch.linalg.cross(z, x), z), dim=-2)
    E = torch.eye(4).repeat(*centre.shape[:-1], 1, 1)
    E[..., :3, :3] = R
    E[..., :3, 3] = -(R @ centre.unsqueeze(-1)).squeeze(-1)
    return E


def make_scene(b: int, m: int, seed: int = 0) -> dict:
    """DTU-like cameras (f ≈ 1157 px at 640×512, sources on a ring ~100 mm around the reference, scene at
    ~650 mm) viewing a slanted plane; full-resolution GT depths and a noisy estimate of the reference
    depth."""
    g = torch.Generator().manual_seed(seed)
    h, w = STAGES["stage3"][0]
    K = torch.tensor([[1157.0, 0, (w - 1) / 2], [0, 1157.0, (h - 1) / 2], [0, 0, 1]]).expand(b, m + 1, 3, 3)
    angle = torch.rand(b, m + 1, generator=g) * 2 * math.pi
    radius = 60 + 80 * torch.rand(b, m + 1, generator=g)
    centre = torch.stack(
        (radius * angle.cos(), radius * angle.sin(), 20 * torch.randn(b, m + 1, generator=g)), -1
    )
    centre[:, 0] = 0
    E = _look_at(centre, torch.tensor([0.0, 0.0, 650.0]) + 10 * torch.randn(b, m + 1, 3, generator=g))
    # Plane n·X = 650 with n = (0.2, -0.1, 1): z-depth along each pixel ray.
    n = torch.tensor([0.2, -0.1, 1.0])
    rays = torch.linalg.inv(K) @ pixel_grid(h, w)  # camera-frame rays with z = 1
    rays_w = E[..., :3, :3].transpose(-1, -2) @ rays
    origin = -(E[..., :3, :3].transpose(-1, -2) @ E[..., :3, 3:])
    depth = ((650 - (n @ origin).squeeze(-1))[..., None] / (n @ rays_w)).reshape(b, m + 1, h, w)
    estimate = depth[:, 0] * (1 + 0.003 * torch.randn(b, h, w, generator=g))
    return {"K": K, "E": E, "depth": depth, "estimate": estimate}


def _stage_inputs(scene: dict, stage: str, device: torch.device) -> tuple:
    (h, w), pixel_thresh, depth_thresh = STAGES[stage]
    step = scene["depth"].shape[-1] // w
    K = scale_intrinsics(scene["K"], 1 / step).to(device)
    E = scene["E"].to(device)
    src = scene["depth"][:, 1:, ::step, ::step].contiguous().to(device)
    est = scene["estimate"][:, ::step, ::step].contiguous().to(device)
    args = (est, K[:, 0], E[:, 0], src, K[:, 1:], E[:, 1:])
    return args, {"pixel_thresh": pixel_thresh, "depth_thresh": depth_thresh}


def time_stages(scene: dict, device: torch.device, repeats: int) -> dict[str, list[float]]:
    """Seconds per call of each stage, ``repeats`` calls after one warm-up."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    timings = {}
    for stage in STAGES:
        args, kwargs = _stage_inputs(scene, stage, device)
        gc_penalty(*args, **kwargs)  # warm-up
        times = []
        for _ in range(repeats):
            sync()
            t0 = time.perf_counter()
            gc_penalty(*args, **kwargs)
            sync()
            times.append(time.perf_counter() - t0)
        timings[stage] = times
    return timings


def _reference_p_mats(scene: dict, stage: str) -> torch.Tensor:
    """``[B, M+1, 2, 4, 4]`` the reference's projection input: extrinsic at ``[..., 0]``, stage K at
    ``[..., 1, :3, :3]``."""
    step = scene["depth"].shape[-1] // STAGES[stage][0][1]
    p = torch.zeros(*scene["E"].shape[:2], 2, 4, 4)
    p[:, :, 0] = scene["E"]
    p[:, :, 1, :3, :3] = scale_intrinsics(scene["K"], 1 / step)
    return p


def side_by_side(scene: dict, repo: Path, repeats: int) -> None:
    """gcmvs and the reference on the same inputs, in turns, on the CPU (module docstring)."""
    b, m = scene["depth"].shape[0], scene["depth"].shape[1] - 1
    ref, module = ref_gc.build_reference(repo, "0.1", m)  # avg_weight_gap "0.1": range [1, 2]
    print(f"gc_penalty B={b} M={m} side by side, CPU, {torch.get_num_threads()} threads; {load_average()}")
    totals = {"gcmvs": [0.0, 0.0], "reference": [0.0, 0.0]}
    for k, stage in enumerate(STAGES):
        args, kwargs = _stage_inputs(scene, stage, torch.device("cpu"))
        est, src = args[0], args[3]
        p_mats, src_gt, conf = _reference_p_mats(scene, stage), list(src.unbind(1)), torch.ones_like(est)

        def reference(k=k, est=est, p_mats=p_mats, src_gt=src_gt, conf=conf):
            with ref_gc._reference_on_cpu(module):
                return ref.generate_geometric_weights(conf, est, p_mats, src_gt, k)[0]

        best = interleaved_best(
            {"gcmvs": lambda a=args, kw=kwargs: gc_penalty(*a, **kw), "reference": reference}, repeats
        )
        equal = ((gc_penalty(*args, **kwargs) - reference()).abs() <= ref_gc.EQUAL_TOL).double().mean()
        print_side_by_side(f"  {stage} {tuple(est.shape[1:])}, {equal.item():.3%} of the pixels equal", best)
        for name, (wall, cpu) in best.items():
            totals[name][0] += wall
            totals[name][1] += cpu
    print_side_by_side("  total of the three stages", {k: tuple(v) for k, v in totals.items()})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--reference-repo", type=Path, default=None, help="checkout of vkvats/GC-MVSNet to time side by side"
    )
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    scene = make_scene(3, 8)
    if args.reference_repo is not None:
        side_by_side(scene, args.reference_repo, args.repeats)
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])
    for device in devices:
        timings = time_stages(scene, device, args.repeats)
        label = f"{device.type}, {torch.get_num_threads()} threads" if device.type == "cpu" else device.type
        print(f"gc_penalty B=3 M=8 ({label}), ms over {args.repeats} calls (min: least disturbed by load):")
        for reduce in (statistics.median, min):
            per_stage = {k: reduce(v) * 1e3 for k, v in timings.items()}
            cells = "  ".join(f"{k} {v:7.1f}" for k, v in per_stage.items())
            print(f"  {reduce.__name__:>6}: {cells}  total {sum(per_stage.values()):7.1f}")


if __name__ == "__main__":
    main()
