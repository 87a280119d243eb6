"""Geometric-consistency (GC) penalty of GC-MVSNet: forward-backward reprojection of the estimated
reference depth through the ground-truth depth of M source views (paper Alg. 1/2; reference
``models/geo_weights.py``).

For every reference pixel ``p`` (integer grid) with estimated depth ``d`` and every source view ``j``:
``X = K_ref⁻¹ [p, 1] d`` is moved to view ``j`` and projected to ``(u, v)`` at source depth ``z``; the source
GT is sampled bilinearly there (zeros outside the image) giving ``d_s``; ``X'' = K_j⁻¹ [u, v, 1] d_s`` is
moved back and projected to ``p''`` at depth ``d''``. The view is inconsistent where
``PDE = ‖p'' − p‖ > pixel_thresh`` or ``RDD = |d'' − d| / d > depth_thresh`` (strict comparisons).
``ξp = 1 + (max_penalty − 1) · count / M``.

Closed form used here (no 3D point is materialised per view). ``X''`` lies on the source ray through ``X``,
so with ``λ = d_s / z`` and ``C`` the source camera centre in the reference frame, ``X'' = C + λ (X − C)``.
Writing ``c = K_ref C``, ``s = 1 − λ``, and using ``K_ref X = d [p, 1]``:

    d'' − d  = s · (c_z − d)                → RDD > τ_d  ⇔  |s| · |c_z − d| > τ_d · d
    p'' − p  = s · (c_xy − p · c_z) / d''   → PDE > τ_p  ⇔  |s| · ‖c_xy − p · c_z‖ > τ_p · |d''|

which is the reference computation in exact arithmetic. Both tests are evaluated squared, as the signs of

    r_RDD = (d'' − d)² − (τ_d d)²       r_PDE = s² · ‖c_xy − p · c_z‖² / τ_p² − d''²

with ``d'' − d = s · (c_z − d)``: no division by ``d''`` or ``d``, no square root, no inf/NaN for any finite
input. Squaring is exact for the decision (both sides are ≥ 0 and x ↦ x² is increasing there), and so is the
sign of a difference: the rounded difference of two finite floats is 0 only when they are equal and never
has the wrong sign, so ``r > 0`` decides like comparing the two terms; a view is inconsistent where
``max(r_RDD, r_PDE) > 0``. Only the rounding of each term (a few ulp) can move a decision, i.e. at a pixel
within float error of a threshold.

Edge behaviour (documented choices):
- A pixel that projects outside a source image or onto zero (invalid) source GT samples ``d_s = 0``, i.e.
  ``X'' = C``, as in the reference; a point at or behind the source camera (``z <= 1e-6``, unchecked in the
  reference) is given ``λ = 0`` too. With ``count_invalid=True`` (the reference) such a view is judged by
  the thresholds like any other, which makes it inconsistent unless the source camera centre itself lies
  within the thresholds of the reference point (a camera on the surface it looks at, impossible for real
  data). Bilinear blends with GT holes are judged by the thresholds, as in the reference.
- ``count_invalid=False`` counts a view only where the pixel lands on valid GT (every bilinear tap with
  non-zero weight inside the image and > 0) in front of the camera; the denominator stays M, so a pixel no
  source sees gets ξp = 1.
- Reference pixels with ``depth <= 0`` count as inconsistent in all M views (ξp = max_penalty), in both
  modes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from gcmvs.geometry import _inv, scale_intrinsics

__all__ = ["gc_penalty", "inconsistency_count", "GCPenalty"]

#: Source depth (scene units) at or below which a projected point is treated as behind the source camera.
_MIN_SRC_DEPTH = 1e-6
#: A bilinear sample of the validity mask below 1 − this has a tap on invalid GT or outside the image.
_VALID_TOL = 1e-4
#: Pixel-view pairs processed at once on the CPU (temporaries stay in cache).
_CHUNK = 2**18


def _check_inputs(depth, intrinsics, extrinsics, src_depths, src_intrinsics, src_extrinsics) -> None:
    args = {
        "depth": depth,
        "intrinsics": intrinsics,
        "extrinsics": extrinsics,
        "src_depths": src_depths,
        "src_intrinsics": src_intrinsics,
        "src_extrinsics": src_extrinsics,
    }
    for name, t in args.items():
        if not isinstance(t, Tensor):
            raise TypeError(f"gc_penalty: {name} must be a torch.Tensor, got {type(t).__name__}")
    if depth.ndim != 3 or src_depths.ndim != 4:
        raise ValueError(
            f"gc_penalty: depth must be [B, H, W] and src_depths [B, M, H, W], "
            f"got {list(depth.shape)} and {list(src_depths.shape)}"
        )
    b, m = depth.shape[0], src_depths.shape[1]
    want = {
        "intrinsics": (b, 3, 3),
        "extrinsics": (b, 4, 4),
        "src_depths": (b, m, *depth.shape[1:]),
        "src_intrinsics": (b, m, 3, 3),
        "src_extrinsics": (b, m, 4, 4),
    }
    for name, shape in want.items():
        if tuple(args[name].shape) != shape:
            raise ValueError(
                f"gc_penalty: {name} must have shape {list(shape)}, got {list(args[name].shape)}"
            )
    for name, t in args.items():
        if t.device != depth.device:
            raise ValueError(f"gc_penalty: {name} is on {t.device}, depth on {depth.device}")
    if m < 1:
        raise ValueError("gc_penalty: src_depths holds no source view (M = 0)")
    if min(depth.shape[1:]) < 2:
        raise ValueError(f"gc_penalty: depth maps must be at least 2×2 pixels, got {list(depth.shape[1:])}")
    if not (depth.is_floating_point() and src_depths.is_floating_point()):
        raise TypeError(
            f"gc_penalty: depth and src_depths must be floating point, got {depth.dtype}, {src_depths.dtype}"
        )


@torch.no_grad()
def inconsistency_count(
    depth: Tensor,
    intrinsics: Tensor,
    extrinsics: Tensor,
    src_depths: Tensor,
    src_intrinsics: Tensor,
    src_extrinsics: Tensor,
    *,
    pixel_thresh: float,
    depth_thresh: float,
    count_invalid: bool = True,
) -> tuple[Tensor, Tensor]:
    """Number of inconsistent source views per reference pixel (see the module docstring).

    Args: as :func:`gc_penalty`.

    Returns:
        ``count`` ``[B, H, W]``: inconsistent views per pixel, and ``views`` ``[B, H, W]``: views judged per
        pixel (M everywhere with ``count_invalid=True``; the views landing on valid GT otherwise). Both in
        the working dtype (float64 for float64 depth, else float32).
    """
    _check_inputs(depth, intrinsics, extrinsics, src_depths, src_intrinsics, src_extrinsics)
    b, h, w = depth.shape
    m = src_depths.shape[1]
    dtype = torch.promote_types(depth.dtype, torch.float32)
    dev = depth.device

    # Per-view constants, composed in float64 (tiny) and cast once.
    K_ref, E_ref = intrinsics.double(), extrinsics.double()
    K_src, E_src = src_intrinsics.double(), src_extrinsics.double()
    to_grid = torch.eye(
        3, dtype=torch.float64, device=dev
    )  # pixels → grid_sample coordinates (align_corners)
    to_grid[0, 0], to_grid[1, 1] = 2 / (w - 1), 2 / (h - 1)
    to_grid[:2, 2] = -1
    ref_to_src = E_src @ _inv(E_ref)[:, None]  # [B, M, 4, 4]
    # [d·x, d·y, d, 1] ↦ [z·gx, z·gy, z]: (gx, gy) the grid_sample coordinate, z the source depth.
    fwd = torch.cat(
        (
            to_grid @ K_src @ ref_to_src[..., :3, :3] @ _inv(K_ref)[:, None],
            to_grid @ K_src @ ref_to_src[..., :3, 3:],
        ),
        dim=-1,
    )
    fwd = fwd.to(dtype).reshape(b, 3 * m, 4)
    c = (K_ref[:, None] @ _inv(ref_to_src)[..., :3, 3:]).to(dtype)  # K_ref · C, [B, M, 3, 1]
    # ‖c_xy − p·c_z‖² / τ_p² = ex² + ey²: per-column and per-row terms.
    xs = torch.arange(w, device=dev, dtype=dtype)
    ys = torch.arange(h, device=dev, dtype=dtype)
    ex2 = ((c[:, :, 0] - xs * c[:, :, 2]) / pixel_thresh).square_().reshape(b, m, 1, w)
    ey2 = ((c[:, :, 1] - ys * c[:, :, 2]) / pixel_thresh).square_().reshape(b, m, h, 1)
    cz = c[:, :, 2]  # [B, M, 1]

    src = src_depths.detach().to(dtype)
    if not count_invalid:
        src = torch.stack((src, (src > 0).to(dtype)), dim=2)
    src = src.reshape(b * m, -1, h, w)
    depth = depth.detach().to(dtype)
    neg_tol = (depth * depth).mul_(-(depth_thresh**2))  # −(τ_d d)²
    count = torch.empty(b, h, w, device=dev, dtype=dtype)
    views = torch.full_like(count, m) if count_invalid else torch.empty_like(count)

    # On the CPU, bands of rows keep the per-view temporaries cache-sized; elsewhere one pass avoids launch
    # overhead. The bands share two buffers: y = [d·x, d·y, d, 1] per pixel and the projections q, whose
    # memory then holds d'' and the two tests.
    rows = max(1, _CHUNK // (b * m * w)) if dev.type == "cpu" else h
    rows = -(-h // -(-h // rows))  # the same number of bands, of even height
    y_buf = torch.ones(b, 4, rows * w, device=dev, dtype=dtype)
    q_buf = torch.empty(b * m * 3 * rows * w, device=dev, dtype=dtype)
    one = torch.ones((), device=dev, dtype=dtype)
    zero = torch.zeros((), device=dev, dtype=dtype)
    band_views = {}
    bands = zip(
        *(
            t.split(rows, dim)
            for t, dim in ((ys, 0), (depth, 1), (neg_tol, 1), (ey2, 2), (count, 1), (views, 1))
        ),
        strict=True,
    )
    for ys_band, d_map, tol, ey2_band, count_band, views_band in bands:
        r = d_map.shape[1]
        if r not in band_views:  # views of the shared buffers for bands of r rows
            n = r * w
            y = y_buf[..., :n]
            q = q_buf[: b * m * 3 * n].view(b, 3 * m, n)
            q4 = q.view(b, m, 3, n)
            band_views[r] = (
                y,
                y[:, 0].view(b, r, w),
                y[:, 1].view(b, r, w),
                y[:, 2].view(b, r, w),
                y[:, 2:3],
                q,
                q4[:, :, 2],
                q4[:, :, :2],
                q4[:, :, :2].reshape(b * m, 2, r, w).permute(0, 2, 3, 1),
                *q4.unbind(2),
            )
        y, y_x, y_y, y_d, d, q, z, q_xy, grid, d_back, rdd, pde = band_views[r]
        n = r * w
        torch.mul(d_map, xs, out=y_x)
        torch.mul(d_map, ys_band[:, None], out=y_y)
        y_d.copy_(d_map)
        torch.bmm(fwd, y, out=q)
        # Source depth z, +inf at or behind the source camera: there grid = 0 and λ = 0, all finite.
        F.threshold(z, _MIN_SRC_DEPTH, float("inf"), inplace=True)
        q_xy.div_(z.unsqueeze(2))
        sampled = F.grid_sample(src, grid, "bilinear", "zeros", align_corners=True).view(b, m, -1, n)
        s = torch.addcdiv(one, sampled[:, :, 0], z, value=-1, out=sampled[:, :, 0])  # 1 − λ
        if not count_invalid:
            judged = ((sampled[:, :, 1] > 1 - _VALID_TOL) & (z < float("inf"))).to(dtype)

        # The tests as signs of differences (module docstring); z is spent, q's memory holds them.
        torch.sub(cz, d, out=rdd).mul_(s)  # d'' − d = s·(c_z − d)
        torch.add(d, rdd, out=d_back)
        torch.addcmul(tol.view(b, 1, n), rdd, rdd, out=rdd)  # (d'' − d)² − (τ_d d)²
        torch.add(ex2, ey2_band, out=pde.view(b, m, r, w))
        pde.mul_(s.square_()).addcmul_(d_back, d_back, value=-1)  # s²·‖c_xy − p·c_z‖²/τ_p² − d''²
        inconsistent = torch.gt(torch.maximum(rdd, pde, out=rdd), zero, out=rdd)  # as 1.0 / 0.0
        if not count_invalid:
            inconsistent.mul_(judged)
            torch.sum(judged, 1, out=views_band.view(b, n))
        torch.sum(inconsistent, 1, out=count_band.view(b, n))

    bad = depth <= 0
    count.masked_fill_(bad, m)
    if not count_invalid:
        views.masked_fill_(bad, m)
    return count, views


def gc_penalty(
    depth: Tensor,
    intrinsics: Tensor,
    extrinsics: Tensor,
    src_depths: Tensor,
    src_intrinsics: Tensor,
    src_extrinsics: Tensor,
    *,
    pixel_thresh: float,
    depth_thresh: float,
    max_penalty: float = 2.0,
    count_invalid: bool = True,
) -> Tensor:
    """Per-pixel GC penalty ξp = 1 + (max_penalty − 1) · count / M (no gradient).

    Args:
        depth: ``[B, H, W]`` estimated reference depth of the stage.
        intrinsics: ``[B, 3, 3]`` reference K at the stage's resolution.
        extrinsics: ``[B, 4, 4]`` reference world → camera.
        src_depths: ``[B, M, H, W]`` ground-truth source depths at the stage's resolution, 0 = invalid.
        src_intrinsics: ``[B, M, 3, 3]``; src_extrinsics: ``[B, M, 4, 4]``.
        pixel_thresh: reprojection distance threshold in pixels of the stage.
        depth_thresh: relative depth difference threshold.
        max_penalty: ξp of a pixel inconsistent in all M views (2: paper range [1, 2]; 3: [1, 3]).
        count_invalid: count views where the pixel leaves the source image or lands on invalid GT as
            inconsistent (the reference); ``False`` skips those views (denominator still M).

    Returns:
        ``[B, H, W]`` penalty in [1, max_penalty], float64 for float64 depth, else float32.
    """
    count, _ = inconsistency_count(
        depth,
        intrinsics,
        extrinsics,
        src_depths,
        src_intrinsics,
        src_extrinsics,
        pixel_thresh=pixel_thresh,
        depth_thresh=depth_thresh,
        count_invalid=count_invalid,
    )
    return count.mul_((max_penalty - 1) / src_depths.shape[1]).add_(1)


class GCPenalty:
    """Configured GC penalty for the cascade stages ``"stage1"…"stageS"`` (S = number of thresholds).

    Args:
        num_gc_views: M, the number of source views checked (the first M of the batch's source views).
        pixel_thresh: per-stage PDE thresholds in pixels of that stage (paper: 1, 0.5, 0.25).
        depth_thresh: per-stage RDD thresholds (paper: 0.01, 0.005, 0.0025).
        max_penalty: upper end of ξp (2: [1, 2]; 3: Table 3's [1, 3]).
        count_invalid: see :func:`gc_penalty`.
        enabled: ``False`` returns ones (plain cross-entropy) and empty stats.

    Stage ``k`` is at scale ``2^(k − S)`` of the full-resolution intrinsics in the batch (1/4, 1/2, 1 for
    S = 3).
    """

    def __init__(
        self,
        num_gc_views: int = 8,
        pixel_thresh: Sequence[float] = (1.0, 0.5, 0.25),
        depth_thresh: Sequence[float] = (0.01, 0.005, 0.0025),
        max_penalty: float = 2.0,
        count_invalid: bool = True,
        enabled: bool = True,
    ) -> None:
        self.pixel_thresh = tuple(float(t) for t in pixel_thresh)
        self.depth_thresh = tuple(float(t) for t in depth_thresh)
        if int(num_gc_views) != num_gc_views or num_gc_views < 1:
            raise ValueError(f"GCPenalty: num_gc_views must be a positive integer, got {num_gc_views!r}")
        if not self.pixel_thresh or len(self.pixel_thresh) != len(self.depth_thresh):
            raise ValueError(
                f"GCPenalty: pixel_thresh {list(self.pixel_thresh)} and depth_thresh "
                f"{list(self.depth_thresh)} need one value per stage each"
            )
        if min(self.pixel_thresh + self.depth_thresh) <= 0:
            raise ValueError("GCPenalty: thresholds must be > 0")
        if max_penalty < 1:
            raise ValueError(f"GCPenalty: max_penalty must be >= 1, got {max_penalty}")
        self.num_gc_views = int(num_gc_views)
        self.max_penalty = float(max_penalty)
        self.count_invalid = bool(count_invalid)
        self.enabled = bool(enabled)

    @property
    def num_stages(self) -> int:
        return len(self.pixel_thresh)

    def __repr__(self) -> str:
        return (
            f"GCPenalty(num_gc_views={self.num_gc_views}, pixel_thresh={list(self.pixel_thresh)}, "
            f"depth_thresh={list(self.depth_thresh)}, max_penalty={self.max_penalty}, "
            f"count_invalid={self.count_invalid}, enabled={self.enabled})"
        )

    def _stage_index(self, stage: str) -> int:
        k = stage.removeprefix("stage") if isinstance(stage, str) else ""
        if not k.isdigit() or not 1 <= int(k) <= self.num_stages:
            raise KeyError(
                f"GCPenalty: unknown stage {stage!r}; expected 'stage1' … 'stage{self.num_stages}'"
            )
        return int(k) - 1

    def __call__(self, stage: str, depth: Tensor, batch: Mapping) -> tuple[Tensor, dict[str, Tensor]]:
        """Penalty of one stage's estimated depth.

        Args:
            stage: ``"stage1"``, ``"stage2"``, …
            depth: ``[B, h, w]`` estimated depth at that stage (detached here).
            batch: the training batch (docs/conventions.md); uses ``intrinsics`` ``[B, V, 3, 3]`` (full
                resolution), ``extrinsics`` ``[B, V, 4, 4]``, ``src_depths[stage]`` ``[B, ≥M, h, w]`` and
                ``mask[stage]`` ``[B, h, w]``.

        Returns:
            ``penalty`` ``[B, h, w]`` and ``stats``: ``mean_penalty`` (mean ξp over valid-GT pixels) and
            ``inconsistent_frac`` (inconsistent share of the judged (valid pixel, view) pairs), 0-dim tensors
            on the depth's device (1 and 0 when no pixel is valid); ``{}`` when disabled.
        """
        k = self._stage_index(stage)
        if not self.enabled:
            return torch.ones_like(depth, dtype=torch.promote_types(depth.dtype, torch.float32)), {}
        m = self.num_gc_views
        src_depths = batch["src_depths"][stage]
        views = batch["extrinsics"].shape[1]
        if src_depths.ndim != 4 or src_depths.shape[1] < m or views < m + 1:
            raise ValueError(
                f"GCPenalty: num_gc_views={m} needs {m} source views, but the batch has "
                f"src_depths[{stage!r}] of shape {list(src_depths.shape)} and {views - 1} source cameras"
            )
        K = scale_intrinsics(batch["intrinsics"][:, : m + 1], 2.0 ** (k + 1 - self.num_stages))
        E = batch["extrinsics"][:, : m + 1]
        count, judged = inconsistency_count(
            depth,
            K[:, 0],
            E[:, 0],
            src_depths[:, :m],
            K[:, 1:],
            E[:, 1:],
            pixel_thresh=self.pixel_thresh[k],
            depth_thresh=self.depth_thresh[k],
            count_invalid=self.count_invalid,
        )
        mask = batch["mask"][stage].to(count.dtype)
        penalty = count * ((self.max_penalty - 1) / m) + 1
        valid = mask.sum()
        pairs = (judged * mask).sum()
        stats = {
            "mean_penalty": torch.where(valid > 0, (penalty * mask).sum() / valid.clamp_min(1), 1.0),
            "inconsistent_frac": (count * mask).sum() / pairs.clamp_min(1),
        }
        return penalty, stats
