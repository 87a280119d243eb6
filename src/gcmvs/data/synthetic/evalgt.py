"""DTU evaluation ground truth for synthetic scans: STL points, observation mask and ground plane.

Written in the layout the DTU evaluation reads (``Points/stl/stl{n:03d}_total.ply``,
``ObsMask/ObsMask{n}_10.mat`` with ``ObsMask``/``BB``/``Res``, ``ObsMask/Plane{n}.mat`` with ``P``), so the
evaluator can be tested against geometry that is known exactly.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import open3d as o3d
import scipy.io
from scipy import ndimage

from gcmvs.atomic import atomic_path
from gcmvs.data.synthetic.scene import Scene, sample_surface
from gcmvs.data.synthetic.viewselect import visibility

__all__ = ["OBS_MARGIN_MM", "OBS_RES_MM", "observed_volume", "stl_points", "write_dtu_eval_gt"]

# The "_10" of ObsMask{n}_10.mat: the observed volume is what lies within 10 mm of an observed surface point.
OBS_MARGIN_MM = 10.0
OBS_RES_MM = 2.0  # voxel size of the observation mask


def stl_points(
    scene: Scene,
    rng: np.random.Generator,
    spacing_mm: float,
    extrinsics: np.ndarray,
    intrinsics: np.ndarray,
    depths: np.ndarray,
    ground_radius_mm: float = 120.0,
) -> np.ndarray:
    """Surface points seen by at least one camera, about ``spacing_mm`` apart (the structured-light scan).

    Args:
        scene: the scan.
        rng: randomness of the surface sampling.
        spacing_mm: target point spacing.
        extrinsics, intrinsics, depths: [V, 4, 4], [V, 3, 3], [V, H, W] cameras and their rendered depth maps.
        ground_radius_mm: ground points are kept only this close to the table origin (the scanned patch).

    Returns:
        [N, 3] float64 world points.
    """
    pts = sample_surface(scene, rng, spacing_mm=spacing_mm, ground_radius_mm=ground_radius_mm)
    seen = visibility(pts, extrinsics, intrinsics, depths, rel_tol=0.005).any(axis=0)
    return pts[seen]


def observed_volume(points: np.ndarray, res: float, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxels within ``margin`` of any point, on a grid of step ``res`` that starts at ``BB[0]``.

    Voxel ``(i, j, k)`` is centred at ``BB[0] + res · (i, j, k)``, so a point ``p`` falls in voxel
    ``round((p - BB[0]) / res)`` (0-based; the MATLAB code adds 1).

    Args:
        points: [N, 3] observed surface points.
        res: voxel size.
        margin: dilation radius, also the padding of the box around the points.

    Returns:
        ``ObsMask`` [nx, ny, nz] bool and ``BB`` [2, 3] float64 (rows: min corner, max corner).
    """
    lo = points.min(axis=0) - margin
    hi = points.max(axis=0) + margin
    shape = np.floor((hi - lo) / res).astype(np.int64) + 1
    idx = np.rint((points - lo) / res).astype(np.int64)
    occupied = np.zeros(shape, bool)
    occupied[tuple(idx.T)] = True
    mask = ndimage.distance_transform_edt(~occupied, sampling=res) <= margin
    return mask, np.stack([lo, hi])


def write_dtu_eval_gt(
    root: str | os.PathLike,
    scan: int,
    points: np.ndarray,
    plane: np.ndarray,
    res: float = OBS_RES_MM,
    margin: float = OBS_MARGIN_MM,
) -> None:
    """Write the three DTU evaluation files of one scan under ``root`` (``Points/`` and ``ObsMask/``).

    Args:
        root: dataset folder.
        scan: scan number n.
        points: [N, 3] STL points (world).
        plane: [4] ground plane, ``plane · [x; 1] > 0`` above it.
        res, margin: observation-mask voxel size and dilation radius.
    """
    root = Path(root)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    with atomic_path(root / "Points" / "stl" / f"stl{scan:03d}_total.ply", suffix=".ply") as tmp:
        if not o3d.io.write_point_cloud(str(tmp), cloud, write_ascii=False):
            raise OSError(f"{tmp}: open3d could not write the point cloud")
    mask, bb = observed_volume(points, res, margin)
    with atomic_path(root / "ObsMask" / f"ObsMask{scan}_10.mat") as tmp:
        scipy.io.savemat(
            tmp, {"ObsMask": mask, "BB": bb, "Res": np.float64(res)}, appendmat=False, do_compression=True
        )
    with atomic_path(root / "ObsMask" / f"Plane{scan}.mat") as tmp:
        scipy.io.savemat(tmp, {"P": np.asarray(plane, np.float64).reshape(4, 1)}, appendmat=False)
