"""GC penalty timing: B=3, M=8, the three DTU training stages (128×160, 256×320, 512×640).

Run ``python -m benchmarks.bench_gc [--repeats N]``. Prints the median (and minimum) wall time per stage
and their sum, on the CPU with torch's thread count as set by the environment, and on CUDA (synchronised)
when a GPU is present.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import torch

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    scene = make_scene(3, 8)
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
