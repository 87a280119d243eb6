"""Ray casting (exact z-depth) and Lambertian shading of synthetic scenes.

Pixel ``(x, y)`` of a camera with intrinsics ``K`` and extrinsics ``E`` is the ray
``C + t · R^T K^-1 [x, y, 1]``: its camera-frame z component is 1, so the hit distance ``t`` *is* the z-depth
(docs/conventions.md).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import open3d as o3d

from gcmvs.data.synthetic.scene import Scene

__all__ = ["Hits", "Renderer", "shade"]


class Hits(NamedTuple):
    """What one camera sees, per pixel; :meth:`crop` restricts it to a sub-grid (e.g. every second pixel).

    Attributes:
        depth: [H, W] float32 z-depth, 0 where the ray hits nothing.
        triangle: [H, W] int64 triangle index, -1 where the ray hits nothing.
        uvs: [H, W, 2] float32 barycentric coordinates of the hit.
        points: [H, W, 3] float64 world hit points (meaningless where ``triangle < 0``).
        view_dirs: [H, W, 3] float64 ray directions (camera → point, not normalised).
    """

    depth: np.ndarray
    triangle: np.ndarray
    uvs: np.ndarray
    points: np.ndarray
    view_dirs: np.ndarray

    def crop(self, rows: slice, cols: slice) -> Hits:
        """The same hits restricted to ``[rows, cols]`` (e.g. strided sampling of a raw render)."""
        return Hits(*(a[rows, cols] for a in self))


class Renderer:
    """An open3d ``RaycastingScene`` built once per scene and cast from any number of cameras."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self._rc = o3d.t.geometry.RaycastingScene()
        self._rc.add_triangles(
            o3d.core.Tensor(scene.vertices.astype(np.float32)),
            o3d.core.Tensor(scene.triangles.astype(np.uint32)),
        )

    def cast(self, extrinsic: np.ndarray, intrinsic: np.ndarray, height: int, width: int) -> Hits:
        """Cast one ray through every integer pixel centre.

        Args:
            extrinsic: [4, 4] world → camera.
            intrinsic: [3, 3] K of the [height, width] image.
            height, width: image size.
        """
        rot, t = extrinsic[:3, :3], extrinsic[:3, 3]
        y, x = np.mgrid[0:height, 0:width].astype(np.float64)
        pix = np.stack([x, y, np.ones_like(x)], axis=-1)
        # world directions with camera-frame z = 1; einsum, not BLAS: tiny inner dimensions (see scene.py)
        dirs = np.einsum("hwj,ij->hwi", pix, rot.T @ np.linalg.inv(intrinsic))
        origin = -rot.T @ t
        rays = np.concatenate([np.broadcast_to(origin, dirs.shape), dirs], axis=-1).astype(np.float32)
        ans = self._rc.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6)))
        depth = ans["t_hit"].numpy().reshape(height, width)
        hit = np.isfinite(depth)
        tri = ans["primitive_ids"].numpy().astype(np.int64).reshape(height, width)
        tri[~hit] = -1
        depth = np.where(hit, depth, 0.0).astype(np.float32)
        points = origin + depth[..., None].astype(np.float64) * dirs
        return Hits(depth, tri, ans["primitive_uvs"].numpy().reshape(height, width, 2), points, dirs)

    def depth(self, extrinsic: np.ndarray, intrinsic: np.ndarray, height: int, width: int) -> np.ndarray:
        """[H, W] float32 z-depth (0 = nothing hit); see :meth:`cast`."""
        return self.cast(extrinsic, intrinsic, height, width).depth


def shade(scene: Scene, hits: Hits, lights: np.ndarray, ambient: float = 0.25) -> np.ndarray:
    """Lambertian images of the same hits under several distant lights (no cast shadows).

    ``colour = albedo · (ambient + (1 - ambient) · max(0, n · l))``, the normal ``n`` turned towards the
    camera; background pixels are black.

    Args:
        scene: the scene the hits belong to.
        hits: one camera's hits, [H, W] maps.
        lights: [L, 3] unit directions towards the lights (world).
        ambient: fraction of light that does not depend on the direction.

    Returns:
        [L, H, W, 3] uint8 RGB.
    """
    h, w = hits.depth.shape
    out = np.zeros((len(lights), h, w, 3), np.uint8)
    valid = hits.triangle >= 0
    if not valid.any():
        return out
    tri = hits.triangle[valid]
    albedo = scene.albedo(hits.points[valid], tri)
    n = scene.normals(tri, hits.uvs[valid].astype(np.float64))
    n *= -np.sign(np.sum(n * hits.view_dirs[valid], axis=1, keepdims=True) + 1e-30)  # two-sided surfaces
    lambert = np.clip(np.einsum("ld,nd->ln", np.asarray(lights, np.float64), n), 0.0, None)  # [L, N]
    light = ambient + (1.0 - ambient) * lambert
    out[:, valid] = np.clip(np.rint(255.0 * albedo[None] * light[..., None]), 0, 255).astype(np.uint8)
    return out
