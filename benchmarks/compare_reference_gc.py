"""GC penalty equivalence check against the reference implementation (vkvats/GC-MVSNet), run as a black box.

Renders z-depth maps of an analytic scene (a finite ground plane plus a box, by ray–plane and ray–slab
intersection) for a reference camera and M source cameras with DTU-like intrinsics and extrinsics (valid depth
in [425, 935] mm, 0 elsewhere, plus a few random GT holes in the sources) at the three training stage sizes.
The estimated reference depth is the GT multiplied by ``1 + N(0, 0.005)``, a random depth in the range where
the GT is invalid, and 0 on 1 % of the pixels. Both the reference ``GeometricWeights`` (paper mode:
``joint_inconsistency_mask``, ``average``, ``dist_thresh 1,0.5,0.25``, ``relative_depth_diff_min_thresh
0.01,0.005,0.0025``, ``avg_weight_gap "0.1"`` → [1, 2] and ``"0.2"`` → [1, 3]) and
:class:`gcmvs.consistency.GCPenalty` (``max_penalty`` 2 and 3) get these inputs; per stage and range the
script prints the share of pixels where the penalties are equal (|Δ| ≤ 1e-5, far below the step 1/M), the
largest |Δ|, the shares of pixels at penalty 1 and at the maximum (to show the case is non-trivial) and the
wall time of each implementation (one call each, noisy on a shared machine).

    python -m benchmarks.compare_reference_gc --reference-repo PATH/TO/GC-MVSNet [--batch 2 --views 8]

The reference repository's ``models`` package must be importable (its top-level ``utils`` module and
``einops`` too, e.g. on ``PYTHONPATH``). The reference hard-codes ``device='cuda'``; so that it runs on the
CPU, two things are patched at run time, only for the duration of its call: ``torch.Tensor.to`` maps a CUDA
device to the CPU, and the reference module's global ``torch`` is replaced by a proxy whose ``device('cuda')``
returns the CPU device (it is passed to ``torch.ones_like``). Nothing in the reference's arithmetic changes.
Remaining differences come from the sampling: the reference samples source GT with ``cv2.remap``
(bilinear weights in 1/32-pixel fixed point), gcmvs with ``grid_sample`` (float weights).
Exits with status 1 when fewer than ``--min-equal`` of the pixels are equal at any stage and range.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import sys
import time
from argparse import Namespace
from pathlib import Path

import numpy as np
import torch

from gcmvs.consistency import GCPenalty
from gcmvs.geometry import scale_intrinsics

#: Stage name → (height, width) of the DTU training stages (full input 512×640).
STAGE_SIZES = {"stage1": (128, 160), "stage2": (256, 320), "stage3": (512, 640)}
PIXEL_THRESH = (1.0, 0.5, 0.25)
DEPTH_THRESH = (0.01, 0.005, 0.0025)
#: Reference ``avg_weight_gap`` string → gcmvs ``max_penalty``.
RANGES = {"0.1": 2.0, "0.2": 3.0}
DEPTH_RANGE = (425.0, 935.0)
#: |Δ| below which two penalties count as equal (float round-off of 1 + S/c; the step is 1/M or 2/M).
EQUAL_TOL = 1e-5


def _look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World → camera 4×4 of a camera at ``centre`` looking at ``target`` (image y towards world −Z)."""
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(np.array([0.0, 0.0, -1.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    E = np.eye(4)
    E[:3, :3] = np.stack((x, y, z))
    E[:3, 3] = -E[:3, :3] @ centre
    return E


def make_cameras(b: int, m: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """DTU-like cameras: full-resolution K ``[3, 3]`` (f ≈ 1446 px at 640×512) and E ``[B, M+1, 4, 4]``.

    The reference camera sits ~620 mm from the scene centre at 55° elevation; the sources are spread over
    ±30° azimuth and ±12° elevation around it, as DTU's neighbouring views are."""
    K = np.array([[1446.2, 0.0, 331.4], [0.0, 1446.2, 265.6], [0.0, 0.0, 1.0]])
    E = np.empty((b, m + 1, 4, 4))
    for i in range(b):
        az = np.deg2rad(np.concatenate(([0.0], rng.uniform(-30, 30, m))) + rng.uniform(0, 360))
        el = np.deg2rad(55 + np.concatenate(([0.0], rng.uniform(-12, 12, m))))
        radius = 620 + rng.uniform(-30, 30, m + 1)
        centres = radius[:, None] * np.stack(
            (np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)), 1
        )
        for v in range(m + 1):
            E[i, v] = _look_at(centres[v], rng.normal(0, 15, 3))
    return K, E


def render_depth(K: np.ndarray, E: np.ndarray, h: int, w: int) -> np.ndarray:
    """Z-depth ``[..., h, w]`` of the plane Z = 0 (|X|, |Y| ≤ 160) and the box [−80, 80]² × [0, 100] for
    cameras ``E`` ``[..., 4, 4]`` with intrinsics ``K`` ``[3, 3]``; 0 outside the depth range or off the
    scene."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.linalg.inv(K) @ np.stack((u, v, np.ones_like(u))).reshape(3, -1)  # camera z = 1: t = depth
    R = E[..., :3, :3]
    d = np.swapaxes(R, -1, -2) @ rays  # world directions [..., 3, N]
    c = -np.swapaxes(R, -1, -2) @ E[..., :3, 3:]  # centres [..., 3, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_plane = -c[..., 2, :] / d[..., 2, :]
        hit = c[..., :2, :] + t_plane[..., None, :] * d[..., :2, :]
        t_plane = np.where((t_plane > 0) & (np.abs(hit) <= 160).all(-2), t_plane, np.inf)
        lo, hi = np.array([-80.0, -80.0, 0.0])[:, None], np.array([80.0, 80.0, 100.0])[:, None]
        t1, t2 = (lo - c) / d, (hi - c) / d
        t_near = np.nanmax(np.minimum(t1, t2), -2)
        t_far = np.nanmin(np.maximum(t1, t2), -2)
    t_box = np.where((t_near <= t_far) & (t_near > 0), t_near, np.inf)
    depth = np.minimum(t_plane, t_box)
    depth = np.where((depth >= DEPTH_RANGE[0]) & (depth <= DEPTH_RANGE[1]), depth, 0.0)
    return depth.reshape(*E.shape[:-2], h, w)


def make_stage(K_full: np.ndarray, E: np.ndarray, stage: int, rng: np.random.Generator) -> dict:
    """GT and estimated depths of one stage (1-based), float32 tensors."""
    h, w = list(STAGE_SIZES.values())[stage - 1]
    K = K_full.copy()
    K[:2] *= 2.0 ** (stage - len(STAGE_SIZES))
    gt = render_depth(K, E, h, w)
    src = gt[:, 1:].copy()
    src[rng.random(src.shape) < 0.01] = 0  # sparse GT holes: bilinear blends with invalid samples
    ref = gt[:, 0]
    est = np.where(ref > 0, ref * (1 + rng.normal(0, 0.005, ref.shape)), rng.uniform(*DEPTH_RANGE, ref.shape))
    est[rng.random(est.shape) < 0.01] = 0
    return {
        "est": torch.from_numpy(est).float(),
        "src": torch.from_numpy(src).float(),
        "mask": torch.from_numpy(ref > 0),
    }


def reference_p_mats(K_full: np.ndarray, E: np.ndarray, stage: int) -> torch.Tensor:
    """``[B, M+1, 2, 4, 4]``: extrinsic at ``[..., 0]``, stage K at ``[..., 1, :3, :3]`` (the reference)."""
    K = torch.from_numpy(K_full).float()
    K = scale_intrinsics(K, 2.0 ** (stage - len(STAGE_SIZES)))
    p = torch.zeros(*E.shape[:2], 2, 4, 4)
    p[:, :, 0] = torch.from_numpy(E).float()
    p[:, :, 1, :3, :3] = K
    return p


class _CpuTorch:
    """Stand-in for the reference module's ``torch``: everything forwarded, ``device('cuda')`` → CPU."""

    def __getattr__(self, name):
        return getattr(torch, name)

    @staticmethod
    def device(*args, **kwargs):
        dev = torch.device(*args, **kwargs)
        return torch.device("cpu") if dev.type == "cuda" else dev


def _to_cpu(dev):
    if isinstance(dev, (str, torch.device)) and torch.device(dev).type == "cuda":
        return torch.device("cpu")
    return dev


@contextlib.contextmanager
def _reference_on_cpu(module):
    """Run ``module`` (the reference ``geo_weights``) with its hard-coded CUDA placements sent to the CPU."""
    orig_to = torch.Tensor.to

    def to(self, *args, **kwargs):
        if "device" in kwargs:
            kwargs["device"] = _to_cpu(kwargs["device"])
        return orig_to(self, *(_to_cpu(a) for a in args), **kwargs)

    orig_torch = module.torch
    torch.Tensor.to, module.torch = to, _CpuTorch()
    try:
        yield
    finally:
        torch.Tensor.to, module.torch = orig_to, orig_torch


def build_reference(repo: Path, gap: str, num_views: int):
    """The reference ``GeometricWeights`` in the paper configuration, and its module."""
    if str(repo) not in sys.path:
        sys.path.insert(0, str(repo))
    try:
        module = importlib.import_module("models.geo_weights")
    except ImportError as err:
        raise SystemExit(f"cannot import models.geo_weights from {repo}: {err}") from err
    args = Namespace(
        mask_type="joint_inconsistency_mask",
        cons2incon_type="average",
        dist_thresh=",".join(map(str, PIXEL_THRESH)),
        relative_depth_diff_min_thresh=",".join(map(str, DEPTH_THRESH)),
        avg_weight_gap=gap,
        geo_mask_sum_thresh=num_views,
        photo_mask_thresh=0.9,
    )
    return module.GeometricWeights(args), module


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reference-repo", type=Path, required=True, help="checkout of vkvats/GC-MVSNet")
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--views", type=int, default=8, help="M, source views checked")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--min-equal", type=float, default=0.999, help="required share of equal pixels")
    args = parser.parse_args(argv)
    if not (args.reference_repo / "models" / "geo_weights.py").is_file():
        parser.error(f"--reference-repo {args.reference_repo}: no models/geo_weights.py there")
    if args.batch < 1 or args.views < 1:
        parser.error("--batch and --views must be >= 1")

    rng = np.random.default_rng(args.seed)
    K_full, E = make_cameras(args.batch, args.views, rng)
    batch = {
        "intrinsics": torch.from_numpy(K_full).float().expand(args.batch, args.views + 1, 3, 3),
        "extrinsics": torch.from_numpy(E).float(),
        "src_depths": {},
        "mask": {},
    }
    stages = {}
    for k, name in enumerate(STAGE_SIZES, 1):
        stages[name] = make_stage(K_full, E, k, rng)
        batch["src_depths"][name] = stages[name]["src"]
        batch["mask"][name] = stages[name]["mask"]

    print(f"B={args.batch} M={args.views} seed={args.seed}; torch threads {torch.get_num_threads()}")
    print(
        f"{'stage':7}{'size':>9}{'range':>8}{'equal':>11}{'max|Δ|':>9}{'ξ=1':>8}{'ξ=max':>8}"
        f"{'ref s':>8}{'gcmvs s':>9}"
    )
    ok = True
    for gap, max_penalty in RANGES.items():
        ref, module = build_reference(args.reference_repo, gap, args.views)
        ours = GCPenalty(args.views, PIXEL_THRESH, DEPTH_THRESH, max_penalty=max_penalty)
        for k, (name, s) in enumerate(stages.items(), 1):
            p_mats = reference_p_mats(K_full, E, k)
            src_gt = list(s["src"].unbind(1))
            confidence = torch.ones_like(s["est"])  # unused by the paper mode
            t0 = time.perf_counter()
            with _reference_on_cpu(module):
                (w_ref,) = ref.generate_geometric_weights(confidence, s["est"], p_mats, src_gt, k - 1)
            t1 = time.perf_counter()
            w_ours, _ = ours(name, s["est"], batch)
            t2 = time.perf_counter()
            diff = (w_ref.double() - w_ours.double()).abs()
            equal = (diff <= EQUAL_TOL).double().mean().item()
            ok &= equal >= args.min_equal
            h, w = STAGE_SIZES[name]
            at_one = (w_ours == 1).double().mean().item()
            at_max = (w_ours == max_penalty).double().mean().item()
            print(
                f"{name:7}{f'{h}x{w}':>9}{f'[1,{max_penalty:g}]':>8}{equal:11.5%}{diff.max().item():9.3f}"
                f"{at_one:8.1%}{at_max:8.1%}{t1 - t0:8.3f}{t2 - t1:9.4f}"
            )
    print("PASS" if ok else f"FAIL: fewer than {args.min_equal:.3%} of the pixels equal")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
