"""Fusibile, natively: the depth fusion the paper's DTU numbers were made with (GC-MVSNet ``test_dtu.sh``
runs the YoYo000/fusibile fork through its ``gipuma.py`` wrapper; evaluation-protocols §4.3), in batched
torch on the CPU or CUDA. :mod:`gcmvs.fusion.gipuma` remains the adapter to the external executable.

For every view ``r`` of the scene (the reference) and every pixel ``p`` of it with depth ``d``:

1. ``X = C_r + d·(K_r R_r)⁻¹ [p, 1]`` (``p`` on the integer grid) is projected into every other view ``s``
   of the scene — not the pair.txt subset — giving pixel ``(u, v)`` and depth ``z`` in ``s``.
2. Where ``0 <= u < W`` and ``0 <= v < H``, the source depth ``d_s`` is interpolated bilinearly at ``(u, v)``.
3. ``s`` is consistent where ``|f·B/z − f·B/d_s| < disp_thresh`` (disparities, ``B = ‖C_r − C_s‖``) and the
   angle between the normals is below ``normal_thresh``.
4. ``p`` gives a point where at least ``num_consistent`` views are consistent: the mean of ``X`` and each
   consistent view's own point ``C_s + d_s·(K_s R_s)⁻¹ [⌊u⌋, ⌊v⌋, 1]``, coloured by the reference image at
   ``p``.

Before that, the wrapper's probability filter zeroes every view's depth where ``confidence <
prob_threshold`` (``gipuma.py::gipuma_filter``; kept: ``confidence >= prob_threshold``), and its fake normals
``(1, 1, 1)/√3`` mark the pixels with depth.

What the protocol leaves open, as fusibile's source decides it (``fusibile.cu``, ``main.cpp``,
``cameraGeometryUtils.h``, ``displayUtils.h`` of YoYo000/fusibile):

- **Views and order.** ``main.cpp::runFusibile`` sorts the ``2333__{id}`` folders by name (ids ``%08d``: by
  number) and ``selectViews(..., false)`` takes all of them as sources; ``fusibile.cu::fusibile_cu`` runs the
  kernel once per view in that order and ``copy_point_cloud_to_host`` appends its points row by row (``y``
  outer, ``x`` inner). Points here come in the same order: views by id, pixels row-major.
- **No merging.** The kernel returns early for pixels in ``used_pixels``, but the code that marks the pixels
  a point used is commented out (the fork's "disable point cloud merging", commit 611ee9f): every reference
  pixel is tested, whatever earlier views produced.
- **Source lookup.** ``tex2D`` on ``normals_depths``, a float4 texture of (normal, depth) created in
  ``main.cpp::addImageToTextureFloatColor`` with ``cudaFilterModeLinear``, unnormalised coordinates, fetched
  at ``(u + 0.5, v + 0.5)``: bilinear interpolation with texel ``i`` at coordinate ``i``, here
  ``grid_sample(align_corners=True)``. Its ``cudaAddressModeWrap`` is not supported for unnormalised
  coordinates, where CUDA clamps (driver API, ``cuTexRefSetAddressMode``): the bilinear taps past the last
  row or column repeat it (``padding_mode="border"``; the lookup is never outside ``[0, W) × [0, H)``).
  Zero depths (holes, filtered pixels) are interpolated like any other value, so a lookup next to a hole gets
  a smaller depth, as in fusibile. Difference: CUDA's linear filter uses 8-bit fractional weights; here they
  are exact (below 1/256 px of lookup position).
- **Bounds.** ``tmp_pt.x >= 0 && tmp_pt.x < cols`` and the same for rows, on the unrounded projection. No test
  that the point lies in front of the source camera: behind it (``z < 0``) the disparities have opposite
  signs and differ by ``f·B·(1/|z| + 1/d_s)``, above any threshold at scene scale. Here ``z`` is clamped to
  ``1e-6``: a point with ``z <= 1e-6`` is not consistent (``1/z = 10⁶`` is far from any ``1/d_s``), which is
  the same outside that impossible case and keeps every coordinate finite.
- **Rounding.** The source point is back-projected at ``(int) tmp_pt``: truncation, i.e. ``⌊u⌋, ⌊v⌋`` (both
  are >= 0), with the interpolated depth; the reference point uses the exact integer pixel. (Computed here
  as ``⌊u + 1⌋ − 1``, the projection giving the texture pixel ``u + 1`` directly.)
- **Disparity.** ``disparityDepthConversion_cu2(f, cam_ref, cam, d) = f·‖C_ref − C‖/d`` for both the
  projected depth ``z`` (``project_on_camera``: the third row of ``P_s X``) and ``d_s``; ``f`` is
  ``cameras[ref].f``, which ``cameraGeometryUtils.h::getCameraParameters`` sets to ``K(0, 0)`` of the first
  camera (by id) for every camera. The test is strict (``<``). Computed here as ``|1/z − 1/d_s| <
  disp_thresh/(f·B)``, the same in exact arithmetic.
- **Cameras.** ``getCameraParameters`` also rebuilds every ``P`` with that first camera's ``K``
  (``transformCamera(..., params.K)``, "assuming K is the same for all cameras"). That is exact for DTU
  (one ``K`` for all views); here each view keeps its own ``K``, so that scenes with per-view intrinsics are
  not distorted — the one deliberate departure.
- **Normals.** ``getAngle_cu``: ``acos`` of the dot product of the reference normal and the interpolated
  source normal (``acos`` of NaN, i.e. a dot above 1, counts as 0); ``--normal_thresh`` is in degrees
  (``main.cpp`` converts it to radians). With the fake normals that dot is the interpolation weight of the
  source taps that have depth, ``w``: the test is ``acos(w) < normal_thresh``. 360° (the wrapper's value)
  disables it, since ``acos <= 180°``.
- **depth_min / depth_max.** Parsed by fusibile, but its kernel never reads them (they only set an unused
  disparity range in ``main.cpp``), and the kernel does not skip reference pixels without depth: their ``X``
  is the camera centre. Here a reference pixel is used only where ``depth_min <= d <= depth_max`` and
  ``d > 0``; with the wrapper's 0.001 and 100000 that removes exactly the pixels without depth. Source
  depths are not range-limited (fusibile does not limit them).
- **Output.** ``copy_point_cloud_to_host`` drops points with any coordinate exactly 0 (its "no point"
  marker), and so does this module. No normals are written.
- **Colours** (second departure). fusibile's ``saveTexture`` is on by default (``algorithmparameters.h``,
  no option turns it off): its colour averages the reference colour with the consistent views' colours
  interpolated at ``(u, v)``, cast to ``int`` (``displayUtils.h::storePlyFileBinaryPointCloud``). Here the
  colour is the reference image's at ``p``, as the protocol states: colours do not enter the DTU or Tanks
  and Temples scores, and the averaging would double the cost of the fusion.

Working precision is the scene's dtype (float32 by default, float64 on request): projections, lookups and
the averaged points; per-view camera constants are composed in float64 and cast once. The projection, source
lookup, consistency test and point sums are batched over all views × a band of pixels (``band`` pixel-view
pairs at a time, in temporaries reused from band to band, so memory stays bounded), the pixels taken
:data:`TILE` × :data:`TILE` tile by tile and the points put back in row-major order; views are fused
independently. Per pair that is one small matrix product for the projection, one ``grid_sample``, a handful
of in-place element-wise passes and one matrix product that sums the consistent views' points and counts
them. The bounds test is folded into the lookup (:func:`lookup_texture`): it is decided on the lookup
coordinate, the same as fusibile's test up to a rounding error of the coordinate.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from gcmvs.fusion.reproject import MIN_SRC_DEPTH

__all__ = ["FUSIBILE_DEFAULTS", "FusibileScene", "fusibile_scene", "fusibile_view", "prob_filter"]

#: ``dtu``: GC-MVSNet ``test_dtu.sh`` (prob 0.0, disparity 0.09 px, 2 consistent views) with the wrapper's
#: ``--normal_thresh=360 --depth_min=0.001 --depth_max=100000``; ``tnt``: GC-MVSNet ``test.py``'s own
#: defaults (0.01, 0.25, 3; its Tanks and Temples script fuses with ``dynamic`` instead).
FUSIBILE_DEFAULTS = {
    "dtu": {
        "prob_threshold": 0.0,
        "disp_thresh": 0.09,
        "num_consistent": 2,
        "normal_thresh": 360.0,
        "depth_min": 0.001,
        "depth_max": 100000.0,
    },
    "tnt": {
        "prob_threshold": 0.01,
        "disp_thresh": 0.25,
        "num_consistent": 3,
        "normal_thresh": 360.0,
        "depth_min": 0.001,
        "depth_max": 100000.0,
    },
}


#: Reference pixels are fused in ``TILE×TILE`` tiles (row-major within a tile and between tiles), not in
#: rows: the lookups of a tile in a source view lie along a narrow bundle of epipolar lines, whose texels
#: stay in the cache (~1.3x faster lookups on a DTU scan than bands of whole rows).
TILE = 64


class FusibileScene(NamedTuple):
    """Every view of a scene on the device, views in id order (the first one gives ``f``).

    Attributes:
        textures: ``[V, C, H + 3, W + 3]`` working dtype: channel 0 the probability-filtered depth (0 = none),
            channel 1 (only with an active normal test) where it is > 0; bordered for the lookup
            (:func:`lookup_texture`).
        images: ``[V, H, W, 3]`` uint8 RGB.
        K: ``[V, 3, 3]``, E: ``[V, 4, 4]`` world → camera, float64.
        normal_cos: ``cos(normal_thresh)`` with an active normal test (threshold below 180°), else None.
    """

    textures: Tensor
    images: Tensor
    K: Tensor
    E: Tensor
    normal_cos: float | None

    @property
    def size(self) -> tuple[int, int]:
        """``(H, W)`` of the maps."""
        return self.images.shape[1], self.images.shape[2]

    def depth(self, row: int) -> Tensor:
        """``[H, W]`` filtered depth of one view (a view of the texture)."""
        h, w = self.size
        return self.textures[row, 0, 1 : h + 1, 1 : w + 1]


def prob_filter(depth: Tensor, confidence: Tensor, prob_threshold: float) -> Tensor:
    """The wrapper's ``depth[prob < prob_threshold] = 0``, out of place; any matching shapes."""
    return depth.masked_fill(confidence < prob_threshold, 0)


def lookup_texture(maps: Tensor) -> Tensor:
    """``[V, C, H, W]`` maps → ``[V, C, H + 3, W + 3]``: fusibile's lookup as one bilinear ``grid_sample``.

    Map pixel ``(x, y)`` sits at ``(x + 1, y + 1)``; the row and column after the last repeat it (CUDA's
    clamp: a lookup at ``W − 1 <= u < W`` reads the last column), and a NaN frame surrounds it all. A lookup
    with any tap on the frame — exactly the lookups outside ``[0, W) × [0, H)`` that reach it — is NaN, and
    ``grid_sample``'s zero padding gives 0 further out: both fail the disparity test, so that no separate
    bounds test is needed.
    """
    v, c, h, w = maps.shape
    out = maps.new_full((v, c, h + 3, w + 3), float("nan"))
    out[:, :, 1 : h + 1, 1 : w + 1] = maps
    out[:, :, 1 : h + 1, w + 1] = maps[:, :, :, w - 1]
    out[:, :, h + 1, 1 : w + 2] = out[:, :, h, 1 : w + 2]
    return out


def fusibile_scene(
    depths: Tensor,
    confidences: Tensor,
    images: Tensor,
    K: Tensor,
    E: Tensor,
    *,
    prob_threshold: float,
    normal_thresh: float,
) -> FusibileScene:
    """:class:`FusibileScene` of ``[V, H, W]`` depths and confidences and ``[V, H, W, 3]`` uint8 images, on
    the depths' device and in their dtype; depths probability-filtered, normal threshold in degrees."""
    if min(depths.shape[1:]) < 2:
        raise ValueError(
            f"fusibile fusion: depth maps must be at least 2×2 pixels, got "
            f"{depths.shape[1]}×{depths.shape[2]}"
        )
    dev, dtype = depths.device, depths.dtype
    depth = prob_filter(depths, confidences.to(dev, dtype), prob_threshold)[:, None]
    thresh = math.radians(normal_thresh)
    active = thresh <= math.pi  # acos <= 180°: a larger threshold passes everything
    maps = torch.cat((depth, (depth > 0).to(dtype)), 1) if active else depth
    return FusibileScene(
        lookup_texture(maps),
        images.to(dev),
        K.to(dev, torch.float64),
        E.to(dev, torch.float64),
        math.cos(thresh) if active else None,
    )


class _ViewConstants(NamedTuple):
    """One reference view's constants for all views of the scene as sources (working dtype).

    Attributes:
        project: ``[V·3, 4]``: ``[d·x, d·y, d, 1]`` of a reference pixel ↦ ``z·(u + 1), z·(v + 1)`` of its
            projection ``(u, v)`` into each view (texture pixels, :func:`lookup_texture`; rows ``2s`` and
            ``2s + 1``), then the depth ``z`` in each view (rows ``2V + s``).
        own: ``[4, 4]``: the same ↦ its world point ``X = C_r + d·(K_r R_r)⁻¹ [x, y, 1]``, then 0.
        disp: ``[V, 1]`` ``disp_thresh / (f·B)``: consistent where ``|1/z − 1/d_s| < disp``; −1 for the
            reference itself (never consistent), inf where ``B = 0`` (fusibile: ``0 < disp_thresh``).
        lift: ``[4, V·4]``: the sum of the consistent views' points from ``d_s·⌊u + 1⌋, d_s·⌊v + 1⌋`` (rows as
            in ``project``), ``d_s`` and the 0/1 consistency of each view: the columns of the
            ``(K_s R_s)⁻¹`` (the third one less the first two: the ``+ 1``) and the centres ``C_s``; then
            the number of consistent views (a row of 0 and 1).
        to_grid: ``(2/(W + 2), 2/(H + 2))``, 0-dim: ``grid_sample`` coordinate ``(u + 1)·to_grid − 1``
            (``align_corners=True``, texture ``W + 3`` wide).
    """

    project: Tensor
    own: Tensor
    disp: Tensor
    lift: Tensor
    to_grid: tuple[Tensor, Tensor]


def _view_constants(scene: FusibileScene, ref: int, disp_thresh: float) -> _ViewConstants:
    K, E = scene.K, scene.E
    v = len(K)
    h, w = scene.size
    cam_to_world = torch.linalg.inv(E)
    centres = cam_to_world[:, :3, 3]  # [V, 3]
    ref_to_src = E @ cam_to_world[ref]  # [V, 4, 4]
    lift_ref = torch.linalg.inv(K[ref])
    to_texture = torch.eye(3, dtype=K.dtype, device=K.device)
    to_texture[:2, 2] = 1  # texture pixel u + 1
    to_texture = to_texture @ K
    project = torch.cat(
        (to_texture @ ref_to_src[:, :3, :3] @ lift_ref, to_texture @ ref_to_src[:, :3, 3:]), -1
    )  # [V, 3, 4]
    project = torch.cat((project[:, :2].reshape(2 * v, 4), project[:, 2]))
    own = torch.cat((cam_to_world[ref, :3, :3] @ lift_ref, centres[ref, :, None]), -1)  # X = C + d·(K R)⁻¹ p
    own = torch.cat((own, own.new_zeros(1, 4)))
    baseline = torch.linalg.vector_norm(centres - centres[ref], dim=1)
    disp = disp_thresh / (K[0, 0, 0] * baseline)
    disp[ref] = -1
    lift = cam_to_world[:, :3, :3] @ torch.linalg.inv(K)  # [V, 3, 3] = (K R)⁻¹
    # columns as the rows of _fuse_band's rays: ⌊u + 1⌋ and ⌊v + 1⌋ of each view, 1 of each view, consistency
    lift = torch.cat(
        (
            lift[:, :, :2].permute(1, 0, 2).reshape(3, 2 * v),
            (lift[:, :, 2] - lift[:, :, :2].sum(2)).T,
            centres.T,
        ),
        1,
    )
    lift = torch.cat((lift, torch.cat((lift.new_zeros(3 * v), lift.new_ones(v)))[None]))
    dtype = scene.textures.dtype
    to_grid = tuple(torch.tensor(2 / (size + 2), dtype=dtype, device=K.device) for size in (w, h))
    return _ViewConstants(project.to(dtype), own.to(dtype), disp[:, None].to(dtype), lift.to(dtype), to_grid)


def _fuse_band(
    scene: FusibileScene,
    c: _ViewConstants,
    x: Tensor,
    y: Tensor,
    d: Tensor,
    work: Tensor,
    *,
    num_consistent: int,
) -> tuple[Tensor, Tensor]:
    """The pixels of a band of reference pixels that give a point, and their points.

    Args:
        x, y, d: ``[n]`` pixel coordinates and depths (all in range), working dtype.
        work: at least ``V·7·n`` values of the working dtype, overwritten: the band's temporaries, reused
            from band to band (fresh ones of this size cost a page fault every few kilobytes).

    Returns:
        ``(keep [n] bool, points [3, n])``: the pixels that give a point and the points (the mean of ``X`` and
        the consistent views' points; meaningless where not kept).
    """
    v = len(c.disp)
    n = len(d)
    pixels = torch.stack((x * d, y * d, d, torch.ones_like(d)))
    # rays [V·4, n]: z·(u + 1), z·(v + 1) per view, then z, then the consistency; afterwards the terms of
    # the points. The consistency is 0/1 in the working dtype (a float comparison output is the fast one).
    rays, grid, tmp = work[: 7 * v * n].split((4 * v * n, 2 * v * n, v * n))
    rays, grid, tmp = rays.view(4 * v, n), grid.view(v, 1, n, 2), tmp.view(v, n)
    torch.mm(c.project, pixels, out=rays[: 3 * v])
    uv, inv_z, mask = rays[: 2 * v].view(v, 2, n), rays[2 * v : 3 * v], rays[3 * v :]
    # At or behind the source camera 1/z = 10**6 is far from any 1/d_s: never consistent, and (u, v) finite.
    inv_z.clamp_min_(MIN_SRC_DEPTH).reciprocal_()
    uv.mul_(inv_z[:, None])
    minus_one = uv.new_tensor(-1.0)
    for k in range(2):  # each coordinate on its own: an interleaved output iterates its size-2 axis innermost
        torch.addcmul(minus_one, uv[:, k], c.to_grid[k], out=grid[:, 0, :, k])
    sampled = F.grid_sample(scene.textures, grid, "bilinear", "zeros", align_corners=True)[:, :, 0]  # V, C, n
    d_s = sampled[:, 0].nan_to_num_(0.0)  # off-image (NaN): no depth, never consistent
    torch.lt(torch.addcdiv(inv_z, inv_z.new_ones(()), d_s, value=-1, out=tmp).abs_(), c.disp, out=mask)
    if scene.normal_cos is not None:  # acos(w) < thresh ⇔ w > cos(thresh); acos of a dot above 1 counts as 0
        mask.mul_(sampled[:, 1] > scene.normal_cos)
    # Consistent views' points C_s + d_s·(K_s R_s)⁻¹ [⌊u⌋, ⌊v⌋, 1], summed as one product: the rows hold
    # d_s·⌊u + 1⌋, d_s·⌊v + 1⌋, d_s where consistent (else 0) and the consistency.
    torch.mul(d_s, mask, out=inv_z)
    uv.floor_().mul_(inv_z[:, None])
    points = torch.addmm(c.own @ pixels, c.lift, rays)  # [4, n]: sums, number of consistent views
    points, count = points[:3], points[3]
    return count >= num_consistent, points.div_(count + 1)


def _tile_order(h: int, w: int, device: torch.device) -> Tensor:
    """``[H·W]`` the row-major pixel indices of an ``H×W`` map, tile by tile (:data:`TILE`)."""
    hb, wb = -(-h // TILE), -(-w // TILE)
    ids = torch.full((hb * TILE, wb * TILE), -1, dtype=torch.long, device=device)
    ids[:h, :w] = torch.arange(h * w, device=device).view(h, w)
    ids = ids.view(hb, TILE, wb, TILE).transpose(1, 2).reshape(-1)
    return ids[ids >= 0]


def fusibile_view(
    scene: FusibileScene,
    ref: int,
    *,
    disp_thresh: float = 0.09,
    num_consistent: int = 2,
    depth_min: float = 0.001,
    depth_max: float = 100000.0,
    band: int = 2**17,
) -> tuple[Tensor, Tensor, Tensor]:
    """The points of one reference view (module docstring).

    Args:
        scene: every view of the scene (:func:`fusibile_scene`).
        ref: the reference's row in ``scene``.
        disp_thresh: disparity threshold in pixels (strict ``<``).
        num_consistent: consistent views needed.
        depth_min, depth_max: reference depths used (inclusive; 0 is never used).
        band: pixel-view pairs per batch (bounds the memory: about 32 bytes each in float32).

    Returns:
        ``(pixels [P], points [P, 3], colours [P, 3])``: int64 row-major pixel indices in increasing order,
        points in the working dtype, the reference image's uint8 RGB.
    """
    h, w = scene.size
    c = _view_constants(scene, ref, disp_thresh)
    depth = scene.depth(ref).reshape(-1)
    index = _tile_order(h, w, depth.device)
    index = index[((depth > 0) & (depth >= depth_min) & (depth <= depth_max))[index]]
    row = index.double().div_(w).floor_()  # exact: integers below 2**53, and a remainder is >= 1/w
    xs, ys = (index - row * w).to(depth.dtype), row.to(depth.dtype)
    ds = depth.index_select(0, index)
    step = min(max(1, band // len(c.disp)), len(index))
    work = depth.new_empty(7 * len(c.disp) * step)
    keep, points = (
        zip(
            *(
                _fuse_band(scene, c, x, y, d, work, num_consistent=num_consistent)
                for x, y, d in zip(xs.split(step), ys.split(step), ds.split(step), strict=True)
            ),
            strict=True,
        )
        if len(index)
        else ((), ())
    )
    if not keep:
        return index, depth.new_empty((0, 3)), scene.images.new_empty((0, 3))
    keep, points = torch.cat(keep), torch.cat(points, 1)
    keep &= (points != 0).all(0)  # fusibile's "no point" is a 0 coordinate
    sel = torch.nonzero(keep).squeeze(1)
    # back to row-major order: each kept pixel's position in sel, at its pixel index
    slot = index.new_full((h * w,), -1)
    slot[index.index_select(0, sel)] = torch.arange(len(sel), device=sel.device)
    kept = torch.nonzero(slot >= 0).squeeze(1)
    sel = sel.index_select(0, slot.index_select(0, kept))
    return kept, points.index_select(1, sel).T, scene.images[ref].reshape(-1, 3).index_select(0, kept)
