"""Camera geometry shared by the network, the geometric-consistency penalty and the fusion.

Conventions (docs/conventions.md): extrinsics ``E`` are 4×4 world → camera, intrinsics ``K`` are 3×3
pinhole matrices with last row ``(0, 0, 1)`` in pixels of their image, pixel centres sit at integer
coordinates, depth is camera-frame z. All functions are batch-first, differentiable unless stated, and keep
the device and dtype of their inputs. Matrix inverses use ``torch.linalg.inv_ex`` so that no call
synchronises with the device; a singular camera matrix is therefore not detected here.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "STAGES",
    "STAGE_SCALES",
    "pixel_grid",
    "backproject",
    "transform_points",
    "relative_pose",
    "project",
    "scale_intrinsics",
    "projection_matrix",
    "normalize_pixel_coords",
    "sample_bilinear",
    "homography_grid",
    "homography_warp",
]

#: The cascade's stages, coarse to fine (the keys of every per-stage dict), and input size / stage size.
STAGES = ("stage1", "stage2", "stage3")
STAGE_SCALES = (4, 2, 1)

#: Pixel coordinate given to points at or behind the camera by :func:`project`: outside any image.
OUTSIDE = -1e6


def _inv(a: Tensor) -> Tensor:
    # linalg.inv checks for singularity with a host sync; inv_ex leaves the result unchecked instead.
    return torch.linalg.inv_ex(a).inverse


def _check(name: str, t: Tensor, ndim: int, tail: tuple[int, ...] = ()) -> None:
    if not isinstance(t, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if t.ndim != ndim or tuple(t.shape[t.ndim - len(tail) :]) != tail:
        want = ", ".join(["*"] * (ndim - len(tail)) + [str(s) for s in tail])
        raise ValueError(f"{name} must have shape [{want}], got {list(t.shape)}")


def pixel_grid(
    h: int, w: int, *, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
) -> Tensor:
    """Homogeneous integer pixel centres of an ``h×w`` image.

    Returns:
        ``[3, h*w]``: rows ``x`` (column), ``y`` (row), ``1``; pixels in row-major order (index ``y*w + x``).
    """
    y, x = torch.meshgrid(
        torch.arange(h, device=device, dtype=dtype),
        torch.arange(w, device=device, dtype=dtype),
        indexing="ij",
    )
    return torch.stack((x.reshape(-1), y.reshape(-1), torch.ones_like(x).reshape(-1)))


def backproject(depth: Tensor, K: Tensor) -> Tensor:
    """Camera-frame points ``K⁻¹ · ([x, y, 1]ᵀ · d)`` of a depth map (the homogeneous pixel is scaled first).

    Args:
        depth: ``[B, H, W]`` z-depth.
        K: ``[B, 3, 3]`` intrinsics of that map.

    Returns:
        ``[B, 3, H, W]`` points; their z equals ``depth``.
    """
    _check("depth", depth, 3)
    _check("K", K, 3, (3, 3))
    b, h, w = depth.shape
    pix = pixel_grid(h, w, device=depth.device, dtype=depth.dtype)
    return (_inv(K) @ (pix * depth.reshape(b, 1, h * w))).reshape(b, 3, h, w)


def transform_points(T: Tensor, X: Tensor) -> Tensor:
    """Apply a 4×4 transform to 3D points: ``T[:3, :3] · X + T[:3, 3]``.

    Args:
        T: ``[B, 4, 4]``.
        X: ``[B, 3, *]`` points, any trailing shape.

    Returns:
        ``[B, 3, *]``.
    """
    _check("T", T, 3, (4, 4))
    if X.ndim < 2 or X.shape[1] != 3:
        raise ValueError(f"X must have shape [B, 3, *], got {list(X.shape)}")
    flat = X.reshape(X.shape[0], 3, -1)
    return torch.baddbmm(T[:, :3, 3:], T[:, :3, :3], flat).reshape(X.shape)


def relative_pose(E_src: Tensor, E_ref: Tensor) -> Tensor:
    """Transform from the reference camera frame to the source camera frame, ``E_src · E_ref⁻¹``.

    Args:
        E_src, E_ref: ``[..., 4, 4]`` world → camera extrinsics (broadcast against each other).
    """
    _check("E_src", E_src, E_src.ndim, (4, 4))
    _check("E_ref", E_ref, E_ref.ndim, (4, 4))
    return E_src @ _inv(E_ref)


def project(X: Tensor, K: Tensor, *, eps: float = 1e-6) -> tuple[Tensor, Tensor]:
    """Pinhole projection of camera-frame points.

    Args:
        X: ``[B, 3, *]`` camera-frame points.
        K: ``[B, 3, 3]``.
        eps: points with ``z <= eps`` (at or behind the camera) get pixel coordinates :data:`OUTSIDE`, so that
            sampling there returns zeros and no inf/NaN is produced.

    Returns:
        ``uv`` ``[B, 2, *]`` pixel coordinates and ``z`` ``[B, *]`` depths.
    """
    _check("K", K, 3, (3, 3))
    if X.ndim < 2 or X.shape[1] != 3:
        raise ValueError(f"X must have shape [B, 3, *], got {list(X.shape)}")
    flat = X.reshape(X.shape[0], 3, -1)
    q = K @ flat
    z = flat[:, 2:]
    front = z > eps
    uv = torch.where(front, q[:, :2] / torch.where(front, z, torch.ones_like(z)), torch.full_like(z, OUTSIDE))
    return uv.reshape(X.shape[0], 2, *X.shape[2:]), z.reshape(X.shape[0], *X.shape[2:])


def scale_intrinsics(K: Tensor, sx: float, sy: float | None = None) -> Tensor:
    """Intrinsics of the image resized by ``(sx, sy)``: rows 0–1 scaled, no half-pixel correction (the
    reference's stage scaling, so a ×0.25 map samples the full grid at integer pixel centres).

    Args:
        K: ``[..., 3, 3]``.
        sx, sy: scale factors; ``sy`` defaults to ``sx``.
    """
    _check("K", K, K.ndim, (3, 3))
    out = K.clone()
    out[..., 0, :] *= sx
    out[..., 1, :] *= sx if sy is None else sy
    return out


def projection_matrix(K: Tensor, E: Tensor) -> Tensor:
    """``P = [[K · E[:3, :4]], [0, 0, 0, 1]]``, the reference's ``proj_matrices`` entry.

    Args:
        K: ``[..., 3, 3]``; E: ``[..., 4, 4]`` (broadcast against each other).

    Returns:
        ``[..., 4, 4]``.
    """
    _check("K", K, K.ndim, (3, 3))
    _check("E", E, E.ndim, (4, 4))
    top = K @ E[..., :3, :]
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1
    return torch.cat((top, bottom), dim=-2)


def normalize_pixel_coords(uv: Tensor, h: int, w: int) -> Tensor:
    """Pixel coordinates → ``grid_sample`` coordinates for ``align_corners=True``: ``x / ((w-1)/2) - 1``.

    Args:
        uv: ``[..., 2]`` (x, y) in pixels of an ``h×w`` image (``h, w >= 2``).
    """
    if h < 2 or w < 2:
        raise ValueError(f"bilinear sampling needs an image of at least 2×2 pixels, got {h}×{w}")
    return torch.stack((uv[..., 0] / ((w - 1) / 2) - 1, uv[..., 1] / ((h - 1) / 2) - 1), dim=-1)


def sample_bilinear(img: Tensor, uv: Tensor) -> Tensor:
    """Bilinear sampling at pixel coordinates with zeros outside the image.

    Same semantics as ``cv2.remap(img, u, v, INTER_LINEAR, BORDER_CONSTANT, 0)`` (taps outside the image
    count as 0), computed in floating point rather than OpenCV's 1/32-pixel fixed point.

    Args:
        img: ``[B, C, H, W]``.
        uv: ``[B, H', W', 2]`` (x, y) pixel coordinates in ``img``.

    Returns:
        ``[B, C, H', W']``.
    """
    _check("img", img, 4)
    _check("uv", uv, 4, (2,))
    grid = normalize_pixel_coords(uv, img.shape[-2], img.shape[-1]).to(img.dtype)
    return F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=True)


def homography_grid(
    src_proj: Tensor, ref_proj: Tensor, depth_hypos: Tensor, h: int, w: int, pixels: slice = slice(None)
) -> Tensor:
    """``grid_sample`` coordinates (``align_corners=True``) in the source view of the reference pixels on
    their fronto-parallel hypothesis planes, the sampling grid of :func:`homography_warp`.

    ``M = P_src · P_ref⁻¹``; ``M[:3, :3] · [x, y, 1]ᵀ · d + M[:3, 3]``; divide by z; points with z < 1e-6 are
    sent out of the image (-99, also replacing the inf/NaN of z == 0); normalise with ``(W-1)/2``. In the
    dtype of the inputs, without gradient.

    Args:
        src_proj, ref_proj: ``[B, 4, 4]`` projection matrices (:func:`projection_matrix`) of an ``h×w`` map.
        depth_hypos: ``[B, D, n]`` depths of the reference pixels ``pixels`` (row-major indices into the
            ``h·w`` pixels; all by default).

    Returns:
        ``[B, D, n, 2]`` (x, y).
    """
    b, d = depth_hypos.shape[:2]
    with torch.no_grad():
        proj = src_proj @ _inv(ref_proj)
        chosen = range(h * w)[pixels]
        if len(chosen) == h * w:
            pix = pixel_grid(h, w, device=proj.device, dtype=proj.dtype)
        else:  # the same rows for those pixels only (a block of the gathered correlation)
            idx = torch.arange(chosen.start, chosen.stop, chosen.step, device=proj.device)
            pix = torch.stack((idx % w, idx // w, torch.ones_like(idx))).to(proj.dtype)
        rot_xyz = proj[:, :3, :3] @ pix  # [B, 3, n]
        pts = rot_xyz.unsqueeze(2) * depth_hypos.reshape(b, 1, d, -1)
        pts += proj[:, :3, 3:].unsqueeze(-1)  # [B, 3, D, n]
        z = pts[:, 2:]
        grid = normalize_pixel_coords((pts[:, :2] / z).permute(0, 2, 3, 1), h, w)
        return grid.masked_fill_((z < 1e-6).permute(0, 2, 3, 1), -99.0)


def homography_warp(src_feat: Tensor, src_proj: Tensor, ref_proj: Tensor, depth_hypos: Tensor) -> Tensor:
    """Plane-sweep warp of source features into the reference view, one fronto-parallel plane per hypothesis.

    Follows the reference ``homo_warping`` step by step so float32 results agree closely with it: the grid
    of :func:`homography_grid`, then ``grid_sample(bilinear, zeros, align_corners=True)``. The sampling
    coordinates carry no gradient: only ``src_feat`` receives one.

    Args:
        src_feat: ``[B, C, h, w]`` source features.
        src_proj, ref_proj: ``[B, 4, 4]`` projection matrices (:func:`projection_matrix`) at the features'
            scale.
        depth_hypos: ``[B, D, h, w]`` reference depth hypotheses.

    Returns:
        ``[B, C, D, h, w]`` warped source features, in float32 at least (also for half-precision features and
        under autocast).
    """
    _check("src_feat", src_feat, 4)
    _check("src_proj", src_proj, 3, (4, 4))
    _check("ref_proj", ref_proj, 3, (4, 4))
    _check("depth_hypos", depth_hypos, 4)
    b, c, h, w = src_feat.shape
    d = depth_hypos.shape[1]
    if depth_hypos.shape != (b, d, h, w) or src_proj.shape[0] != b or ref_proj.shape[0] != b:
        raise ValueError(
            f"homography_warp: src_feat {list(src_feat.shape)}, src_proj {list(src_proj.shape)}, ref_proj "
            f"{list(ref_proj.shape)} and depth_hypos {list(depth_hypos.shape)} disagree on B, h or w"
        )
    # Pixel coordinates need fp32 at least: under autocast (fp16/bf16 matmuls) the grid would be off by
    # pixels, so build it with autocast off and sample the features upcast rather than the grid cast down.
    dtype = warp_dtype(src_proj, src_feat)
    with torch.autocast(src_feat.device.type, enabled=False):
        grid = homography_grid(src_proj.to(dtype), ref_proj.to(dtype), depth_hypos.to(dtype), h, w)
        warped = F.grid_sample(
            src_feat.to(dtype),
            grid.reshape(b, d * h, w, 2),
            mode="bilinear",
            padding_mode="zeros",
            align_corners=True,
        )
    return warped.reshape(b, c, d, h, w)


def warp_dtype(src_proj: Tensor, src_feat: Tensor) -> torch.dtype:
    """The dtype a plane-sweep warp computes in: that of the inputs, float32 at least."""
    return torch.promote_types(torch.promote_types(src_proj.dtype, src_feat.dtype), torch.float32)
