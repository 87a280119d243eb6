"""Equivalence check against the reference implementation (vkvats/GC-MVSNet), run as a black box.

Builds the reference ``GCMVSNet`` with random weights on the CPU, saves its state dict as a reference
checkpoint, loads that through :func:`gcmvs.models.reference.load_reference_checkpoint`, feeds both networks
the same random images with DTU-like cameras and depth range, and prints, per stage, the largest
probability-volume difference and the fraction of pixels with equal WTA depth; ``--grad`` also compares every
parameter gradient.

    python -m benchmarks.compare_reference --reference-repo PATH/TO/GC-MVSNet

The reference repository's ``models`` package must be importable from PATH together with its dependency
``einops`` (e.g. on ``PYTHONPATH``). Its model path runs on the CPU unchanged, so nothing is patched for the
default float32 run. ``--dtype float64`` (to tell float32 round-off from real differences) has to replace
the reference's ``homo_warping``, which hard-codes a float32 pixel grid, by gcmvs's ``homography_warp`` at
run time; the float32 run compares the reference's own warp.
Exits with status 1 when prob volumes differ by more than ``--prob-tol``, fewer than ``--min-depth-equal`` of
the depth pixels are equal, or (``--grad``) a gradient differs by more than ``--grad-tol`` relative (checked
by default only with ``--dtype float64``).
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from gcmvs.geometry import STAGE_SCALES, STAGES, homography_warp, scale_intrinsics
from gcmvs.models.reference import forward_reference_format, load_reference_checkpoint, reference_key_map

NDEPTHS = (48, 32, 8)


def _rot_y(deg: float) -> torch.Tensor:
    a = math.radians(deg)
    return torch.tensor([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])


def dtu_like_cameras(batch: int, views: int, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Full-resolution K [B, V, 3, 3] and world-to-camera E [B, V, 4, 4].

    DTU's focal length (361.5 px at 160×128, scaled to ``width``); sources rotated by ±8°, ±16°, … about a
    point 650 mm in front of the reference (2° more per sample), plus a small vertical offset so that the
    epipolar geometry is not degenerate.
    """
    f = 361.5 * width / 160
    k = torch.tensor([[f, 0.0, 0.518 * width], [0.0, f, 0.516 * height], [0.0, 0.0, 1.0]])
    centre = torch.tensor([0.0, 0.0, 650.0])
    extr = torch.eye(4).repeat(batch, views, 1, 1)
    for b in range(batch):
        for v in range(1, views):
            rot = _rot_y((8.0 + 2.0 * b) * (1 if v % 2 else -1) * ((v + 1) // 2))
            extr[b, v, :3, :3] = rot
            extr[b, v, :3, 3] = centre - rot @ centre  # rotate the camera about the scene centre
            extr[b, v, 1, 3] += 5.0 * v
    return k.expand(batch, views, 3, 3).clone(), extr


def dtu_like_inputs(batch: int, views: int, height: int, width: int, seed: int, mixed_ranges: bool) -> dict:
    """Reference-format inputs: random images, :func:`dtu_like_cameras`, DTU's float32 hypotheses.

    With ``mixed_ranges`` sample b > 0 gets its own depth range (start 425 + 40·b mm, interval
    2.65·(1 + 0.2·b)), which exercises the reference's batch-element-0 interval.
    """
    gen = torch.Generator().manual_seed(seed)
    imgs = torch.rand(batch, views, 3, height, width, generator=gen)
    k, extr = dtu_like_cameras(batch, views, height, width)
    proj = {}
    for stage, scale in zip(STAGES, STAGE_SCALES, strict=True):
        p = torch.zeros(batch, views, 2, 4, 4)
        p[:, :, 0] = extr
        p[:, :, 1, :3, :3] = scale_intrinsics(k, 1.0 / scale)
        proj[stage] = p
    ranges = [
        (425.0 + 40.0 * b, 2.65 * (1 + 0.2 * b)) if mixed_ranges else (425.0, 2.65) for b in range(batch)
    ]
    depth_values = np.stack(
        [np.arange(start, start + step * 192, step, dtype=np.float32)[:192] for start, step in ranges]
    )
    return {"imgs": imgs, "proj_matrices": proj, "depth_values": torch.from_numpy(depth_values)}


def build_reference(repo: Path, ratios: tuple[float, ...], float64: bool):
    sys.path.insert(0, str(repo))
    try:
        module = importlib.import_module("models.GCMVSNet")
    except ImportError as err:
        raise SystemExit(
            f"cannot import the reference 'models' package from {repo}: {err} "
            "(it needs einops on the Python path)"
        ) from err
    if float64:
        module.homo_warping = homography_warp  # the reference's warp only runs in float32
    return module.GCMVSNet(
        ndepths=list(NDEPTHS),
        depth_interals_ratio=list(ratios),
        share_cr=False,
        grad_method="detach",
        arch_mode="fpn",
        cr_base_chs=[8, 8, 8],
    )


def _gradients(model, run, inputs: dict, seed: int) -> dict[str, torch.Tensor]:
    """Parameter gradients of ``Σ_s Σ prob_s · c_s`` (c_s random from ``seed``) after ``run(inputs)``."""
    model.train()
    model.zero_grad(set_to_none=True)
    out = run(inputs)
    gen = torch.Generator().manual_seed(seed)
    loss = 0.0
    for stage in STAGES:
        prob = out[stage]["prob_volume"]
        loss = loss + (prob * torch.rand(prob.shape, generator=gen, dtype=torch.float64).to(prob)).sum()
    loss.backward()
    return {name: p.grad for name, p in model.named_parameters()}


def compare_gradients(ref, ours, inputs: dict, seed: int, rel_tol: float | None) -> bool:
    """Compare every parameter gradient of the two networks, per part (worst max|Δg| / max|g| of its tensors).

    A test in float64, where identical maths agrees to ~1e-13. In float32 the worst tensors differ by a few
    per cent, and the reference's own float32 gradients differ from its float64 ones by even more (up to
    ~0.25 measured at 64×96), so float32 differences are only printed unless ``rel_tol`` is given.
    """

    def part(ref_key: str) -> str:
        head = ref_key.split(".")
        return ".".join(head[:2]) if ref_key.startswith("cost_") else head[0]

    mapping = reference_key_map(ours)
    g_ref = _gradients(ref, lambda x: ref(**x), inputs, seed)
    g_ours = {
        mapping[k]: g
        for k, g in _gradients(ours, lambda x: forward_reference_format(ours, **x), inputs, seed).items()
    }
    worst: dict[str, float] = {}
    for key, g in g_ref.items():
        if (g is None) != (g_ours[key] is None):
            print(f"gradient present in only one network: {key}")
            return False
        if g is not None:
            diff = ((g_ours[key] - g).abs().max() / g.abs().max().clamp_min(1e-30)).item()
            worst[part(key)] = max(worst.get(part(key), 0.0), diff)
    print(
        "gradients, worst max|Δg|/max|g_ref| per part: "
        + ", ".join(f"{name} {diff:.1e}" for name, diff in worst.items())
    )
    return rel_tol is None or max(worst.values()) <= rel_tol


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reference-repo", type=Path, required=True, help="checkout of vkvats/GC-MVSNet")
    parser.add_argument("--height", type=int, default=128)
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--views", type=int, default=3)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ratios", type=float, nargs=3, default=(2.0, 0.8, 0.4))
    parser.add_argument("--mixed-ranges", action="store_true", help="give each sample its own depth range")
    parser.add_argument(
        "--grad",
        action="store_true",
        help="also compare parameter gradients of a random linear loss on the prob volumes (train mode)",
    )
    parser.add_argument("--prob-tol", type=float, default=1e-4)
    parser.add_argument("--min-depth-equal", type=float, default=0.995)
    parser.add_argument(
        "--grad-tol",
        type=float,
        default=None,
        help="max |Δg| / max |g_ref| per part (default 1e-9 in float64; float32 "
        "differences are only printed unless this is given)",
    )
    parser.add_argument(
        "--dtype",
        choices=("float32", "float64"),
        default="float32",
        help="float64 separates float32 round-off from real differences",
    )
    args = parser.parse_args(argv)

    dtype = getattr(torch, args.dtype)
    torch.manual_seed(args.seed)
    ref = build_reference(args.reference_repo, tuple(args.ratios), dtype == torch.float64).eval()
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Path(tmp) / "reference.ckpt"
        torch.save({"epoch": 0, "model": ref.state_dict(), "optimizer": {}}, ckpt)
        ours = load_reference_checkpoint(ckpt, depth_interval_ratios=tuple(args.ratios), ndepths=NDEPTHS)

    inputs = dtu_like_inputs(args.batch, args.views, args.height, args.width, args.seed, args.mixed_ranges)
    ref.to(dtype)
    ours.to(dtype)
    inputs = {
        "imgs": inputs["imgs"].to(dtype),
        "proj_matrices": {k: v.to(dtype) for k, v in inputs["proj_matrices"].items()},
        "depth_values": inputs["depth_values"].to(dtype),
    }
    with torch.no_grad():
        t0 = time.perf_counter()
        out_ref = ref(inputs["imgs"], inputs["proj_matrices"], inputs["depth_values"])
        t1 = time.perf_counter()
        out_ours = forward_reference_format(ours, **inputs)
        t2 = time.perf_counter()

    print(
        f"input B={args.batch} V={args.views} {args.height}x{args.width} {args.dtype}, ratios "
        f"{tuple(args.ratios)}, seed {args.seed}, mixed ranges {args.mixed_ranges}"
    )
    print(f"forward (no_grad, noisy shared CPU): reference {t1 - t0:.2f} s, gcmvs {t2 - t1:.2f} s")
    print(f"{'stage':<8}{'max|Δprob|':>12}{'max|Δhypo|':>12}{'depth equal':>13}{'max|Δconf|':>12}")
    ok = True
    for stage in STAGES:
        a, b = out_ref[stage], out_ours[stage]
        dprob = (a["prob_volume"] - b["prob_volume"]).abs().max().item()
        dhyp = (a["depth_values"] - b["depth_values"]).abs().max().item()
        equal = (a["depth"] == b["depth"]).double().mean().item()
        dconf = (a["photometric_confidence"] - b["photometric_confidence"]).abs().max().item()
        print(f"{stage:<8}{dprob:>12.2e}{dhyp:>12.2e}{equal:>12.2%}{dconf:>12.2e}")
        ok &= dprob <= args.prob_tol and equal >= args.min_depth_equal
    top_equal = all(torch.equal(out_ours[k], out_ours["stage3"][k]) for k in out_ours["stage3"])
    print(
        f"top-level keys equal stage 3: {top_equal}; keys match the reference: "
        f"{set(out_ref) >= set(out_ours) and set(out_ref['stage1']) == set(out_ours['stage1'])}"
    )
    if args.grad:
        grad_tol = args.grad_tol if args.grad_tol is not None else (1e-9 if dtype == torch.float64 else None)
        ok &= compare_gradients(ref, ours, inputs, args.seed, grad_tol)
    print("PASS" if ok else "FAIL (see the tolerances in --help)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
