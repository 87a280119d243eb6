"""Forward-backward reprojection of a reference depth map through the estimated depth of its source views:
the consistency check of every depth-map fusion (evaluation-protocols §4, "common geometry").

For reference pixel ``p`` (integer grid) with depth ``d > 0`` and source view ``j``:
``X = K_ref⁻¹ [p, 1] d`` is moved to view ``j`` and projected to ``(u, v)`` at source depth ``z``; the
source's estimated depth is sampled bilinearly there (zeros outside the image, pixel centres at integer
coordinates) giving ``d_s``; ``X'' = K_j⁻¹ [u, v, 1] d_s`` is moved back and projected to ``p''`` at depth
``d''``. Returned per (source, pixel): ``dist = ‖p'' − p‖``, ``rel = |d'' − d| / d`` and ``d''``.

``X''`` is evaluated in the closed form of :mod:`gcmvs.consistency` (no second 3D point per view): with
``λ = d_s / z``, ``s = 1 − λ`` and ``c = K_ref C_j`` (``C_j`` the source centre in the reference frame),
``d'' − d = s (c_z − d)`` and ``p'' − p = s (c_xy − p c_z) / d''``, the reference computation in exact
arithmetic. It is also better conditioned: a consistent pixel has ``s ≈ 0`` and its small distance is not the
difference of two large pixel coordinates.

Edge behaviour: a point at or behind the source camera (``z <= 1e-6``; unchecked in the reference) gets
``λ = 0`` like a sample outside the image or on a hole, so that ``X''`` is the source camera centre and the
view fails any realistic threshold, as in the reference. Reference pixels with ``d <= 0`` get
``dist = rel = inf`` and ``d'' = 0``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from gcmvs.geometry import backproject, relative_pose, transform_points

__all__ = [
    "Reprojection",
    "Sources",
    "pixel_points",
    "reproject",
    "reproject_pixels",
    "reproject_through",
    "prepare_sources",
    "world_points",
]

#: Source depth (scene units) at or below which a projected point is treated as behind the source camera.
MIN_SRC_DEPTH = 1e-6


class Reprojection(NamedTuple):
    """Result of :func:`reproject`, all ``[B, S, H, W]`` in the working dtype.

    Attributes:
        dist: reprojected pixel distance ``‖p'' − p‖`` (reference pixels).
        rel: relative depth difference ``|d'' − d| / d``.
        depth: reprojected depth ``d''`` in the reference frame.
    """

    dist: Tensor
    rel: Tensor
    depth: Tensor


def _check(ref_depth, ref_K, ref_E, src_depths, src_K, src_E) -> None:
    if ref_depth.ndim != 3 or src_depths.ndim != 4:
        raise ValueError(
            f"reproject: ref_depth must be [B, H, W] and src_depths [B, S, H, W], got "
            f"{list(ref_depth.shape)} and {list(src_depths.shape)}"
        )
    b, s = ref_depth.shape[0], src_depths.shape[1]
    want = {
        "ref_K": (ref_K, (b, 3, 3)),
        "ref_E": (ref_E, (b, 4, 4)),
        "src_depths": (src_depths, (b, s, *ref_depth.shape[1:])),
        "src_K": (src_K, (b, s, 3, 3)),
        "src_E": (src_E, (b, s, 4, 4)),
    }
    for name, (t, shape) in want.items():
        if tuple(t.shape) != shape:
            raise ValueError(f"reproject: {name} must have shape {list(shape)}, got {list(t.shape)}")
    if min(ref_depth.shape[1:]) < 2:
        raise ValueError(
            f"reproject: depth maps must be at least 2×2 pixels, got {list(ref_depth.shape[1:])}"
        )


@torch.no_grad()
def reproject(
    ref_depth: Tensor,
    ref_K: Tensor,
    ref_E: Tensor,
    src_depths: Tensor,
    src_K: Tensor,
    src_E: Tensor,
    *,
    rows: tuple[int, int] | None = None,
) -> Reprojection:
    """Reproject every reference pixel through every source view at once (module docstring).

    Args:
        ref_depth: ``[B, H, W]`` reference depth, 0 = none.
        ref_K: ``[B, 3, 3]``; ref_E: ``[B, 4, 4]`` world → camera.
        src_depths: ``[B, S, H, W]`` the sources' estimated depths at the same size, 0 = none.
        src_K: ``[B, S, 3, 3]``; src_E: ``[B, S, 4, 4]``.
        rows: ``(r0, r1)``: reproject only reference rows ``r0:r1``; the sources are sampled whole.

    Returns:
        :class:`Reprojection` of ``[B, S, r1 − r0, W]`` (default ``[B, S, H, W]``) tensors, float64 for
        float64 depth, else float32, on the depth's device. ``S = 0`` gives empty tensors.
    """
    _check(ref_depth, ref_K, ref_E, src_depths, src_K, src_E)
    b, h, w = ref_depth.shape
    r0, r1 = rows if rows is not None else (0, h)
    if not 0 <= r0 < r1 <= h:
        raise ValueError(f"reproject: rows {rows} outside the {h} rows of the map")
    index = torch.arange(r0 * w, r1 * w, device=ref_depth.device)
    rp = reproject_pixels(ref_depth, index, ref_K, ref_E, src_depths, src_K, src_E)
    return Reprojection(*(t.reshape(b, -1, r1 - r0, w) for t in rp))


class Sources(NamedTuple):
    """What :func:`reproject_pixels` needs of a reference view's sources, computed once for all its bands
    (:func:`prepare_sources`).

    Attributes:
        fwd: ``[B, 3·S, 4]``: ``[d·x, d·y, d, 1] ↦ [z·gx, z·gy, z]`` per source, (gx, gy) the grid_sample
            coordinate of the projection (u, v), z the source depth.
        centre: ``[B, S, 3, 1]``: ``c = K_ref·C``, C the source centre in the reference frame.
        depths: ``[B·S, 1, H, W]`` the sources' depths, the grid_sample input.
    """

    fwd: Tensor
    centre: Tensor
    depths: Tensor


@torch.no_grad()
def prepare_sources(
    ref_K: Tensor, ref_E: Tensor, src_depths: Tensor, src_K: Tensor, src_E: Tensor, dtype: torch.dtype
) -> Sources:
    """The :class:`Sources` of :func:`reproject_pixels` in the working ``dtype`` (shapes as there, S > 0)."""
    b, s, h, w = src_depths.shape
    # Per-view constants composed in float64 (tiny) and cast once.
    K_ref, K_src = ref_K.double(), src_K.double()
    ref_to_src = relative_pose(src_E.double(), ref_E.double()[:, None])  # [B, S, 4, 4]
    # The pixel → grid normalisation of geometry.sample_bilinear, folded into the projection (no extra pass).
    to_grid = torch.eye(3, dtype=torch.float64, device=src_depths.device)
    to_grid[0, 0], to_grid[1, 1] = 2 / (w - 1), 2 / (h - 1)
    to_grid[:2, 2] = -1
    fwd = torch.cat(
        (
            to_grid @ K_src @ ref_to_src[..., :3, :3] @ torch.linalg.inv(K_ref)[:, None],
            to_grid @ K_src @ ref_to_src[..., :3, 3:],
        ),
        dim=-1,
    )
    centre = K_ref[:, None] @ torch.linalg.inv(ref_to_src)[..., :3, 3:]
    return Sources(
        fwd.to(dtype).reshape(b, 3 * s, 4), centre.to(dtype), src_depths.to(dtype).reshape(-1, 1, h, w)
    )


@torch.no_grad()
def reproject_pixels(
    ref_depth: Tensor,
    index: Tensor,
    ref_K: Tensor,
    ref_E: Tensor,
    src_depths: Tensor,
    src_K: Tensor,
    src_E: Tensor,
) -> Reprojection:
    """:func:`reproject` of the reference pixels ``index`` only (fusion skips the pixels it cannot keep).

    Args:
        ref_depth: ``[B, H, W]`` reference depth, 0 = none.
        index: ``[n]`` int64 row-major pixel indices ``y·W + x`` into ``H·W``, shared by the batch.
        ref_K, ref_E, src_depths, src_K, src_E: as :func:`reproject`.

    Returns:
        :class:`Reprojection` of ``[B, S, n]`` tensors (dtype and device as :func:`reproject`).
    """
    _check(ref_depth, ref_K, ref_E, src_depths, src_K, src_E)
    b, h, w = ref_depth.shape
    s, n = src_depths.shape[1], len(index)
    if index.ndim != 1 or (n and not 0 <= int(index.min()) <= int(index.max()) < h * w):
        raise ValueError(
            f"reproject_pixels: index must be [n] pixel indices in [0, {h * w}), "
            f"got shape {list(index.shape)}"
        )
    dtype = torch.promote_types(ref_depth.dtype, torch.float32)
    if s == 0:
        empty = ref_depth.new_empty((b, 0, n), dtype=dtype)
        return Reprojection(empty, empty, empty)
    srcs = prepare_sources(ref_K, ref_E, src_depths, src_K, src_E, dtype)
    return reproject_through(srcs, ref_depth.reshape(b, h * w)[:, index].to(dtype), index)


@torch.no_grad()
def reproject_through(srcs: Sources, d: Tensor, index: Tensor) -> Reprojection:
    """:func:`reproject_pixels` through prepared :class:`Sources`: ``d`` ``[B, n]`` the depths of the
    reference pixels ``index`` ``[n]``, in the sources' dtype; unchecked."""
    fwd, centre, src = srcs
    b, s, n = d.shape[0], centre.shape[1], len(index)
    h, w = src.shape[2:]
    dtype, dev = d.dtype, d.device
    x, y = (index % w).to(dtype), (index // w).to(dtype)
    hom = torch.empty((b, 4, n), dtype=dtype, device=dev)  # [d·x, d·y, d, 1]
    torch.mul(x, d, out=hom[:, 0])
    torch.mul(y, d, out=hom[:, 1])
    hom[:, 2], hom[:, 3] = d, 1
    d = d.reshape(b, 1, n)
    q = torch.bmm(fwd, hom).reshape(b, s, 3, n)
    # 1/z, and 0 at or behind the source camera: there the grid is 0 and λ = d_s / z = 0, all finite.
    inv_z = F.threshold(q[:, :, 2], MIN_SRC_DEPTH, float("inf")).reciprocal_()
    # written straight in grid_sample's [B·S, 1, n, 2] layout: no transposed copy
    grid = torch.empty((b * s, 1, n, 2), dtype=dtype, device=dev)
    torch.mul(q[:, :, :2], inv_z.unsqueeze(2), out=grid.reshape(b, s, n, 2).transpose(2, 3))
    del q
    sampled = F.grid_sample(src, grid, "bilinear", "zeros", align_corners=True).reshape(b, s, n)
    del grid
    shrink = torch.addcmul(torch.ones((), dtype=dtype, device=dev), sampled, inv_z, value=-1)  # s = 1 − λ
    del sampled, inv_z
    step = (centre[:, :, 2] - d).mul_(shrink)  # d'' − d = s (c_z − d)
    depth = step + d
    rel = step.abs_().div_(d)
    # |s|·‖c_xy − p·c_z‖/|d''| = |s·‖…‖/d''|
    ex = torch.addcmul(centre[:, :, 0], x, centre[:, :, 2], value=-1)
    ey = torch.addcmul(centre[:, :, 1], y, centre[:, :, 2], value=-1)
    dist = torch.hypot(ex, ey).mul_(shrink).div_(depth).abs_()

    bad = d <= 0
    if bad.any():  # [B, 1, n]: cheap to test, and fusion passes none
        dist.masked_fill_(bad, float("inf"))
        rel.masked_fill_(bad, float("inf"))
        depth.masked_fill_(bad, 0)
    return Reprojection(dist, rel, depth)


def world_points(depth: Tensor, K: Tensor, E: Tensor) -> Tensor:
    """World points ``E⁻¹ · K⁻¹ [p, 1] d`` of every pixel of a depth map.

    Args:
        depth: ``[B, H, W]``; K: ``[B, 3, 3]``; E: ``[B, 4, 4]`` world → camera.

    Returns:
        ``[B, 3, H, W]`` in the dtype of ``depth``.
    """
    cam_to_world = torch.linalg.inv(E.double()).to(depth.dtype)
    return transform_points(cam_to_world, backproject(depth, K.to(depth.dtype)))


def pixel_points(index: Tensor, depth: Tensor, width: int, K: Tensor, E: Tensor) -> Tensor:
    """World points ``E⁻¹ · K⁻¹ [p, 1] d`` of chosen pixels (the fusion's output points).

    Args:
        index: ``[n]`` row-major pixel indices ``y·width + x``.
        depth: ``[n]`` their depths.
        width: the map's width.
        K: ``[3, 3]``; E: ``[4, 4]`` world → camera.

    Returns:
        ``[n, 3]`` in the dtype of ``depth``.
    """
    x, y = (index % width).to(depth.dtype), (index // width).to(depth.dtype)
    pix = torch.stack((x, y, torch.ones_like(depth)))
    cam_to_world = torch.linalg.inv(E.double())
    lift = torch.cat((cam_to_world[:3, :3] @ torch.linalg.inv(K.double()), cam_to_world[:3, 3:]), 1)  # [3, 4]
    lift = lift.to(depth.dtype)
    return torch.addmm(lift[:, 3], (pix * depth).T, lift[:, :3].T)
