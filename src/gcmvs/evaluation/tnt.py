"""Tanks and Temples: precision, recall and F-score at τ (the official toolbox's metric and alignment) and the
online submission (one PLY and one camera log per scene).

Only the training scenes have public ground truth (Barn, Caterpillar, Church, Courthouse, Ignatius,
Meetingroom, Truck; τ in :data:`TAU`), in the toolbox's layout, one folder per scene (:func:`tnt_gt_files`)::

    {scene}/{scene}.ply                    ground-truth points
    {scene}/{scene}.json                   crop volume (open3d's selection-polygon format)
    {scene}/{scene}_trans.txt              4x4 alignment, reference COLMAP frame -> GT frame
    {scene}/{scene}_COLMAP_SfM.log         reference camera trajectory (COLMAP frame)
    {scene}/{scene}_mapping_reference.txt  frame mapping, read only for logs of more than 1600 poses

The intermediate and advanced scenes (:data:`TNT_SCENES`) are scored online from ``{scene}.ply`` and
``{scene}.log`` (:func:`package_submission`).

The toolbox's ``run.py`` aligns the reconstruction, then scores it. Alignment: :func:`align_trajectory`
(camera-centre RANSAC of the reconstruction's log against the reference trajectory moved by ``X_trans.txt``)
or ``X_trans.txt`` itself for a reconstruction in the reference COLMAP frame (as MVSNet-family outputs are),
then :func:`refine_alignment` (three point-to-point ICP refinements with scaling inside the crop). Scoring
(:func:`evaluate_tnt`, the toolbox's ``EvaluateHisto``): transform the reconstruction into the GT frame, crop
both clouds with the scene's volume, voxel-downsample both at τ/2, take nearest-neighbour distances both ways;
precision = share of reconstruction points within τ of the GT, recall = share of GT points within τ of the
reconstruction, F = 2PR/(P+R); :func:`pr_curves` are the toolbox's cumulative curves.
"""

from __future__ import annotations

import csv
import filecmp
import glob
import io
import os
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import open3d as o3d

from gcmvs.atomic import atomic_write
from gcmvs.data.errors import MVSFormatError
from gcmvs.data.io import read_cam, read_pair
from gcmvs.evaluation.dtu import read_points, require_file

__all__ = [
    "ICP_CRITERIA",
    "TAU",
    "TNT_SCENES",
    "align_trajectory",
    "evaluate_tnt",
    "evaluate_tnt_scenes",
    "find_clouds",
    "format_tnt_markdown",
    "package_submission",
    "ply_vertex_count",
    "pr_curves",
    "read_crop",
    "read_log",
    "read_mapping",
    "read_transform",
    "refine_alignment",
    "resolve_gt",
    "scene_extrinsics",
    "scene_outputs",
    "select_scenes",
    "tnt_distances",
    "tnt_gt_files",
    "write_log",
    "write_tnt_scores",
]

TAU = {
    "Barn": 0.01,
    "Caterpillar": 0.005,
    "Church": 0.025,
    "Courthouse": 0.025,
    "Ignatius": 0.003,
    "Meetingroom": 0.01,
    "Truck": 0.005,
}
#: The scenes of the online benchmark, by group.
TNT_SCENES = {
    "intermediate": ("Family", "Francis", "Horse", "Lighthouse", "M60", "Panther", "Playground", "Train"),
    "advanced": ("Auditorium", "Ballroom", "Courtroom", "Museum", "Palace", "Temple"),
}
#: The toolbox's last ICP step thins both clouds uniformly to about this many points.
_MAX_ICP_POINTS = 4_000_000
#: The toolbox's ICP stopping rule. It calls ``ICPConvergenceCriteria(1e-6, 20)``: positional, so relative
#: fitness 1e-6 and relative RMSE 20 (not 20 iterations), and the default cap of 30 iterations. An RMSE change
#: of 20 scene units always passes, so ICP stops once the fitness (inlier share) changes by less than 1e-6.
ICP_CRITERIA = {"relative_fitness": 1e-6, "relative_rmse": 20.0, "max_iteration": 30}
#: The toolbox's three ICP steps: (voxel size, max correspondence distance) in units of τ; None: no voxels,
#: the clouds thinned uniformly to about :data:`_MAX_ICP_POINTS` (``registration_vol_ds`` twice, then
#: ``registration_unif``).
_ICP_STEPS = ((1.0, 80.0), (0.5, 20.0), (None, 2.0))
#: Nearest target points kept per source point by :func:`_icp` between its searches.
_ICP_CANDIDATES = 6
#: The toolbox's camera-centre RANSAC: inlier distance (GT units), sample size, iterations. Its
#: ``max_validation`` (1e5) has no counterpart in open3d >= 0.12, which stops at 99.9 % confidence instead.
_RANSAC_DISTANCE, _RANSAC_N, _RANSAC_ITERATIONS = 0.2, 6, 100_000
#: Logs longer than this are every frame of the video; the mapping file picks the reference's frames.
_MAX_LOG_POSES = 1600
#: The toolbox's curves: cumulative shares up to this many τ, in bins of τ / 100.
_PLOT_STRETCH = 5
_SCORE_KEYS = ("precision", "recall", "fscore")


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))


def _apply(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``[N, 3]`` points moved by the ``[4, 4]`` similarity ``transform``."""
    return points @ transform[:3, :3].T + transform[:3, 3]


# --- ground truth
def tnt_gt_files(gt_root: str | os.PathLike, scene: str) -> dict[str, Path]:
    """The toolbox's files of ``scene`` under ``gt_root`` (module docstring; they need not exist): keys
    ``points``, ``crop``, ``trans``, ``trajectory``, ``mapping``."""
    folder = Path(gt_root) / scene
    return {
        "points": folder / f"{scene}.ply",
        "crop": folder / f"{scene}.json",
        "trans": folder / f"{scene}_trans.txt",
        "trajectory": folder / f"{scene}_COLMAP_SfM.log",
        "mapping": folder / f"{scene}_mapping_reference.txt",
    }


def resolve_gt(gt: str | os.PathLike) -> tuple[Path, str | None]:
    """The ground-truth root and, when ``gt`` is one scene's folder (the toolbox's ``--dataset-dir``,
    recognised by its ``{name}.json`` or ``{name}.ply``), that scene's name; otherwise ``(gt, None)``."""
    gt = Path(gt)
    if not gt.is_dir():
        raise FileNotFoundError(
            f"{gt}: Tanks and Temples ground truth not found (expected a scene folder "
            f"SCENE/ with SCENE.ply, SCENE.json, SCENE_trans.txt, or the folder above)"
        )
    files = tnt_gt_files(gt.parent, gt.name)
    if files["crop"].is_file() or files["points"].is_file():
        return gt.parent, gt.name
    return gt, None


def read_crop(path: str | os.PathLike) -> o3d.visualization.SelectionPolygonVolume:
    """The scene's crop volume (``X.json``, open3d's selection-polygon format), with a clear error."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such crop-volume file")
    volume = o3d.visualization.read_selection_polygon_volume(str(path))
    if len(volume.bounding_polygon) < 3:
        raise ValueError(
            f"{path}: not a selection-polygon volume (needs a bounding_polygon of >= 3 points, "
            f"orthogonal_axis, axis_min, axis_max)"
        )
    return volume


def read_transform(path: str | os.PathLike) -> np.ndarray:
    """A 4x4 alignment matrix as text (``X_trans.txt``: 4 rows of 4 numbers, last row ``0 0 0 1``).

    Returns:
        ``[4, 4]`` float64.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such alignment file")
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    try:
        matrix = np.array(rows, dtype=np.float64)
    except ValueError:
        raise MVSFormatError.at(path, "expected 4 rows of 4 numbers (a 4x4 matrix)") from None
    if matrix.shape != (4, 4) or not np.isfinite(matrix).all():
        raise MVSFormatError.at(
            path, f"expected 4 rows of 4 finite numbers, got {[len(r) for r in rows]} numbers per row"
        )
    if not np.allclose(matrix[3], [0, 0, 0, 1]) or abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
        raise MVSFormatError.at(
            path, f"not an invertible similarity (last row {matrix[3].tolist()}, expected 0 0 0 1)"
        )
    return matrix


def read_log(path: str | os.PathLike) -> np.ndarray:
    """A redwood ``.log`` camera trajectory (per pose a metadata line of 3 integers, then the 4x4
    camera-to-world matrix), as the toolbox reads it.

    Returns:
        ``[K, 4, 4]`` float64 camera-to-world poses, in file order.
    """
    path = Path(path)
    require_file(path, "camera log")
    lines = [line.split() for line in path.read_text(errors="replace").splitlines() if line.strip()]
    if not lines or len(lines) % 5:
        raise MVSFormatError.at(
            path,
            f"{len(lines)} non-empty lines: a camera log has 5 per pose (a line "
            f"'id id frame' and 4 rows of the camera-to-world matrix)",
        )
    poses = np.empty((len(lines) // 5, 4, 4))
    for k in range(len(poses)):
        block = lines[5 * k + 1 : 5 * k + 5]
        try:
            poses[k] = np.array(block, dtype=np.float64)
        except ValueError:
            raise MVSFormatError.at(
                path, "expected 4 rows of 4 numbers after the metadata line", line=5 * k + 2
            ) from None
    if not np.isfinite(poses).all():
        raise MVSFormatError.at(path, "non-finite numbers in a camera pose")
    return poses


def read_mapping(path: str | os.PathLike) -> np.ndarray:
    """The toolbox's ``X_mapping_reference.txt``: the count of sampled frames, the count of all frames,
    then per sampled frame ``index frame`` (frame 1-based).

    Returns:
        ``[S]`` 0-based indices into the full trajectory.
    """
    path = Path(path)
    require_file(path, "frame mapping (needed for a log of more than 1600 poses)")
    words = path.read_text().split()
    try:
        count, frames = int(words[0]), np.array(words[2:], dtype=np.int64).reshape(-1, 2)[:, 1]
    except (IndexError, ValueError):
        raise MVSFormatError.at(path, "expected two counts, then 'index frame' integer pairs") from None
    if len(frames) != count or (frames < 1).any():
        raise MVSFormatError.at(path, f"declares {count} frames, holds {len(frames)} pairs with frames >= 1")
    return frames - 1


# --- alignment
def align_trajectory(
    poses: np.ndarray,
    reference: np.ndarray,
    gt_trans: np.ndarray,
    mapping: np.ndarray | None = None,
    seed: int = 0,
) -> np.ndarray:
    """The toolbox's ``trajectory_alignment``: the similarity taking the reconstruction's camera centres to
    the reference ones (moved into the GT frame by ``gt_trans``), from RANSAC over the pairs ``(i, i)``:
    point-to-point with scaling, 6-point samples, inliers within 0.2, up to 1e5 iterations.

    open3d's RANSAC draws samples at random (seeded here with ``seed``; its threads still share the draws in
    no fixed order): with exact cameras every sample gives the same similarity to rounding (~1e-12 relative);
    with noisy ones the chosen sample can differ between runs by about the camera noise, which the ICP
    refinement then absorbs.

    Args:
        poses: ``[K, 4, 4]`` camera-to-world poses of the reconstruction (:func:`read_log`).
        reference: ``[R, 4, 4]`` the scene's ``X_COLMAP_SfM.log`` poses.
        gt_trans: ``[4, 4]`` ``X_trans.txt``, reference frame -> GT frame.
        mapping: indices of the reference frames in ``poses`` (:func:`read_mapping`), used when K > 1600.

    Returns:
        ``[4, 4]`` reconstruction -> GT frame.
    """
    if len(poses) > _MAX_LOG_POSES:
        if mapping is None:
            raise ValueError(
                f"the log has {len(poses)} poses (> {_MAX_LOG_POSES}: every video frame) and no "
                f"frame mapping was given"
            )
        if mapping.max() >= len(poses):
            raise ValueError(f"the frame mapping names frame {mapping.max() + 1}, the log has {len(poses)}")
        poses = poses[mapping]
    if len(poses) < len(reference):
        raise ValueError(
            f"the log has {len(poses)} poses, the reference trajectory {len(reference)}: the "
            f"toolbox pairs them by position, one per reference image"
        )
    reg = o3d.pipelines.registration
    source = _cloud(poses[: len(reference), :3, 3])
    target = _cloud(_apply(gt_trans, reference[:, :3, 3]))
    pairs = o3d.utility.Vector2iVector(np.repeat(np.arange(len(reference), dtype=np.int32)[:, None], 2, 1))
    o3d.utility.random.seed(seed)
    result = reg.registration_ransac_based_on_correspondence(
        source,
        target,
        pairs,
        _RANSAC_DISTANCE,
        reg.TransformationEstimationPointToPoint(with_scaling=True),
        _RANSAC_N,
        [],
        reg.RANSACConvergenceCriteria(max_iteration=_RANSAC_ITERATIONS),
    )
    if result.fitness == 0:
        raise ValueError(
            f"no similarity brings the log's camera centres within {_RANSAC_DISTANCE} of the "
            f"reference trajectory's (is it this scene's log, in image order?)"
        )
    return np.asarray(result.transformation)


def _thin(cloud: o3d.geometry.PointCloud) -> o3d.geometry.PointCloud:
    """Every k-th point, k = round(n / 4e6), once there are more than :data:`_MAX_ICP_POINTS` (the toolbox's
    ``uniform`` step; Python's round, as the toolbox's)."""
    if len(cloud.points) <= _MAX_ICP_POINTS:
        return cloud
    return cloud.uniform_down_sample(int(round(len(cloud.points) / _MAX_ICP_POINTS)))


def _moved_and_cropped(points: np.ndarray, transform: np.ndarray, crop) -> o3d.geometry.PointCloud:
    return crop.crop_point_cloud(_cloud(_apply(transform, points)))


def _umeyama(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The least-squares similarity ``target ≈ c R source + t`` of paired ``[K, 3]`` points (Umeyama 1991, the
    formula of open3d's point-to-point estimation with scaling); the identity for fewer than 3 pairs.

    Returns:
        ``[4, 4]``.
    """
    transform = np.eye(4)
    if len(source) < 3:
        return transform
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    source_centred = source - source_mean
    u, singular, vt = np.linalg.svd((target - target_mean).T @ source_centred / len(source))
    sign = np.array([1.0, 1.0, -1.0 if np.linalg.det(u) * np.linalg.det(vt) < 0 else 1.0])
    rotation = (u * sign) @ vt
    scale = singular @ sign / (np.einsum("ij,ij->", source_centred, source_centred) / len(source))
    transform[:3, :3] = scale * rotation
    transform[:3, 3] = target_mean - scale * rotation @ source_mean
    return transform


def _spatial_order(points: np.ndarray, cells: int = 64) -> np.ndarray:
    """``[N]`` permutation sorting ``[N, 3]`` points by the cell of a ``cells``-per-side grid over their
    bounding box (x, then y, then z): nearby points become nearby in memory, which makes the k-d tree
    queries of :func:`_icp` ~3x faster than in open3d's voxel (hash) order. The ICP result does not depend on
    the order beyond rounding."""
    extent = np.ptp(points, axis=0).max()
    key = np.floor((points - points.min(axis=0)) * (cells / extent if extent > 0 else 0.0)).astype(np.int64)
    return np.lexsort(key.T[::-1])


def _icp(source: np.ndarray, target: np.ndarray, threshold: float) -> np.ndarray:
    """open3d's ``registration_icp`` with point-to-point estimation with scaling, from the identity, under
    :data:`ICP_CRITERIA`: pair each source point with its nearest target point when nearer than
    ``threshold``, fit :func:`_umeyama`, move, repeat until fitness (paired share) and RMSE (of the paired
    distances) change by less than the criteria. The same loop as open3d's (transforms equal to ~1e-14), with
    batched exact k-nearest queries (open3d's tensor k-d tree) on points in :func:`_spatial_order`, and only
    where the answer is not already known (below), where open3d's loop runs a radius-bounded hybrid search
    per point every iteration: ~3x fewer CPU seconds on the benchmark's case, most at the toolbox's large
    thresholds, where far outliers make the bounded search costly.

    Args:
        source: ``[N, 3]``; target: ``[M, 3]``; threshold: max correspondence distance.

    Returns:
        ``[4, 4]`` source -> target.
    """
    source, target = source[_spatial_order(source)], target[_spatial_order(target)]
    search = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(target))
    search.knn_index()
    k = min(_ICP_CANDIDATES, len(target))
    # Searches are skipped where their answer is known. A search keeps a point's k nearest target points as
    # candidates; since then the point has moved by at most ``travel`` (sum of its moves), so every other
    # target point is now at least the k-th distance then less ``travel`` away: the nearest candidate is the
    # nearest target point while nearer than that (the test below), and a point stays unpaired while its
    # nearest distance then less ``travel`` exceeds the threshold. The distances carry float64 rounding of
    # ~1e-15 x the coordinates over the <= 31 moves; ``slack`` covers it 1e5-fold.
    candidates, travel = np.zeros((len(source), k), dtype=np.int64), np.zeros(len(source))
    candidate_points = np.zeros((k, len(source), 3))
    nearest, bound = np.zeros(len(source)), np.zeros(len(source))  # nothing known: every point searched
    slack = 1e-9 * max(np.abs(source).max(), np.abs(target).max(), threshold)

    def match(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        index, distance2 = candidates[:, 0].copy(), np.full(len(points), np.inf)
        for column, at in enumerate(candidate_points):
            offsets = points - at
            d2 = np.einsum("ij,ij->i", offsets, offsets)
            nearer = d2 < distance2
            index[nearer], distance2[nearer] = candidates[nearer, column], d2[nearer]
        unpaired = nearest - travel > threshold + slack
        query = ~unpaired & ~(np.sqrt(distance2) < bound - travel - slack)
        found, found2 = (a.numpy() for a in search.knn_search(o3d.core.Tensor(points[query]), k))
        candidates[query], index[query], distance2[query] = found, found[:, 0], found2[:, 0]
        travel[query] = 0.0
        candidate_points[:, query] = target[found.T]
        nearest[query] = np.sqrt(found2[:, 0])
        bound[query] = np.sqrt(found2[:, -1]) if k < len(target) else np.inf
        paired = ~unpaired & (distance2 < threshold * threshold)  # open3d's test, on squared distances
        count = int(paired.sum())
        rmse = float(np.sqrt(distance2[paired].sum() / count)) if count else 0.0
        return paired, index, count / len(points), rmse

    moved, transform = source, np.eye(4)
    paired, index, fitness, rmse = match(moved)
    for _ in range(ICP_CRITERIA["max_iteration"]):
        update = _umeyama(moved[paired], target[index[paired]])
        previous_points, moved, transform = moved, _apply(update, moved), update @ transform
        travel += np.sqrt(np.einsum("ij,ij->i", moved - previous_points, moved - previous_points))
        previous = fitness, rmse
        paired, index, fitness, rmse = match(moved)
        if (
            abs(fitness - previous[0]) < ICP_CRITERIA["relative_fitness"]
            and abs(rmse - previous[1]) < ICP_CRITERIA["relative_rmse"]
        ):
            break
    return transform


def refine_alignment(
    points: np.ndarray, gt_points: np.ndarray, tau: float, crop, init: np.ndarray
) -> np.ndarray:
    """The toolbox's three ICP refinements (point-to-point with scaling, each stopped by
    :data:`ICP_CRITERIA`, open3d's loop as :func:`_icp`): voxels τ with threshold 80τ, voxels
    τ/2 with 20τ, then the clouds thinned to ~4e6 points with 2τ. Each step moves the reconstruction by
    the transform so far, crops it, downsamples it, and runs ICP from the identity against the cropped,
    equally downsampled GT.

    Args:
        points: ``[N, 3]`` reconstruction (finite).
        gt_points: ``[M, 3]`` ground truth (cropped or not: cropping is idempotent).
        tau: the scene's threshold; crop: :func:`read_crop` volume; init: ``[4, 4]`` start.

    Returns:
        ``[4, 4]`` reconstruction -> GT frame.
    """
    target = crop.crop_point_cloud(_cloud(gt_points))
    transform = np.asarray(init, dtype=np.float64)
    for voxel, threshold in _ICP_STEPS:
        source = _moved_and_cropped(points, transform, crop)
        if voxel is None:
            source, tgt = _thin(source), _thin(target)
        else:
            source, tgt = source.voxel_down_sample(voxel * tau), target.voxel_down_sample(voxel * tau)
        if len(source.points) == 0 or len(tgt.points) == 0:
            raise ValueError(
                f"nothing to align inside the crop volume: {len(source.points)} reconstruction "
                f"and {len(tgt.points)} ground-truth points"
            )
        transform = _icp(np.asarray(source.points), np.asarray(tgt.points), threshold * tau) @ transform
    return transform


# --- scoring
def tnt_distances(
    points: np.ndarray, gt_points: np.ndarray, tau: float, crop=None, transform: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, int]:
    """Nearest-neighbour distances both ways after the toolbox's preparation (move, crop, τ/2 voxels).

    Args:
        points: ``[N, 3]`` reconstruction (non-finite points are dropped and counted).
        gt_points: ``[M, 3]`` ground truth.
        tau: distance threshold, scene units (metres for Tanks and Temples).
        crop: a :func:`read_crop` volume applied to both clouds, or None.
        transform: ``[4, 4]`` reconstruction -> GT frame, applied first (None: identity).

    Returns:
        ``[n]`` distances of the prepared reconstruction points to the GT, ``[m]`` of the prepared GT points
        to the reconstruction, and the number of non-finite points dropped.
    """
    points = np.asarray(points, dtype=np.float64)
    finite = np.isfinite(points).all(axis=1)
    points = points[finite] if not finite.all() else points
    recon = _cloud(points if transform is None else _apply(np.asarray(transform), points))
    gt = _cloud(gt_points)
    if crop is not None:
        recon, gt = crop.crop_point_cloud(recon), crop.crop_point_cloud(gt)
    recon, gt = recon.voxel_down_sample(tau / 2), gt.voxel_down_sample(tau / 2)
    if len(recon.points) == 0 or len(gt.points) == 0:
        raise ValueError(
            f"nothing to score inside the crop volume: {len(recon.points)} reconstruction and "
            f"{len(gt.points)} ground-truth points"
        )
    d_recon = np.asarray(recon.compute_point_cloud_distance(gt))
    d_gt = np.asarray(gt.compute_point_cloud_distance(recon))
    return d_recon, d_gt, int((~finite).sum())


def _scores(d_recon: np.ndarray, d_gt: np.ndarray, tau: float) -> dict[str, float]:
    precision, recall = float((d_recon < tau).mean()), float((d_gt < tau).mean())
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"precision": precision, "recall": recall, "fscore": fscore}


def evaluate_tnt(
    points: np.ndarray, gt_points: np.ndarray, tau: float, crop=None, transform: np.ndarray | None = None
) -> dict[str, float]:
    """Precision, recall and F-score (fractions in [0, 1]) of a reconstruction at threshold ``tau``
    (arguments of :func:`tnt_distances`).

    Returns:
        ``precision``, ``recall``, ``fscore``, ``n_points`` and ``n_gt`` (after crop and τ/2 voxels),
        ``n_nan_dropped``.
    """
    d_recon, d_gt, dropped = tnt_distances(points, gt_points, tau, crop, transform)
    return {
        **_scores(d_recon, d_gt, tau),
        "n_points": len(d_recon),
        "n_gt": len(d_gt),
        "n_nan_dropped": dropped,
    }


def pr_curves(d_recon: np.ndarray, d_gt: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The toolbox's curves: the share of points within each distance, in bins of τ/100 up to 5τ.

    Returns:
        ``[B + 1]`` bin edges, ``[B]`` cumulative precision and ``[B]`` cumulative recall (fractions at the
        upper edges; distances past the last edge are not counted, as in the toolbox).
    """
    bins = np.arange(0, tau * _PLOT_STRETCH, tau / 100)  # the toolbox's expression: B = len(bins) - 1
    cum = [np.cumsum(np.histogram(d, bins)[0]) / len(d) for d in (d_recon, d_gt)]
    return bins, cum[0], cum[1]


# --- scenes
def find_clouds(source: str | os.PathLike) -> dict[str, Path]:
    """``{scene: cloud}`` from a folder of ``{scene}.ply`` files (the leaderboard's names), a glob of them
    (e.g. ``outputs/tnt/*/dynamic_fusion/*.ply``, what ``python -m gcmvs.fusion --dataset tnt`` writes) or
    one ``.ply`` file (its scene named by its stem).

    Raises:
        FileNotFoundError: neither a folder, a file nor a glob; ValueError: two files name one scene.
    """
    source = os.fspath(source)
    if Path(source).is_dir():
        matches = sorted(Path(source).glob("*.ply"))
    elif Path(source).is_file():
        matches = [Path(source)]
    elif glob.has_magic(source):
        matches = [Path(p) for p in sorted(glob.glob(source)) if Path(p).is_file()]
    else:
        raise FileNotFoundError(
            f"{source}: no such point-cloud file or folder (and it is not a glob pattern)"
        )
    found: dict[str, Path] = {}
    for path in matches:
        if path.stem in found:
            raise ValueError(f"{found[path.stem]} and {path}: two point clouds of scene {path.stem}")
        found[path.stem] = path
    return found


def _scene_tau(scene: str, tau: float | None) -> float:
    if tau is not None:
        return tau
    if scene not in TAU:
        raise ValueError(
            f"{scene}: no threshold known (τ is given for the training scenes {', '.join(TAU)}); pass --tau"
        )
    return TAU[scene]


def _same_file(a: Path, b: Path) -> bool:
    """One file under two names: the same resolved path, or the same inode (a hard link, a bind mount)."""
    return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))


def _check_inputs(clouds: Mapping[str, Path], gt_root: Path, logs: Mapping[str, Path]) -> None:
    """Every file of every scene present, and no reconstruction that is a ground-truth file."""
    for scene, path in clouds.items():
        files = tnt_gt_files(gt_root, scene)
        require_file(path, f"reconstruction of {scene}")
        if not files["points"].parent.is_dir():
            present = sorted(p.name for p in gt_root.iterdir() if p.is_dir())
            raise FileNotFoundError(
                f"{files['points'].parent}: no ground-truth folder of {scene} (looked "
                f"for {scene}/{scene}.ply under {gt_root}; scene folders there: "
                f"{', '.join(present) or 'none'})"
            )
        needed = {"points": "ground-truth points", "crop": "crop volume", "trans": "alignment (COLMAP -> GT)"}
        if scene in logs:
            require_file(logs[scene], f"camera log of the reconstruction of {scene}")
            needed["trajectory"] = "reference trajectory (COLMAP SfM log)"
        for key, what in needed.items():
            require_file(files[key], f"{what} of {scene}")
        if _same_file(path, files["points"]):
            raise ValueError(
                f"{path}: the reconstruction of {scene} is the ground-truth file "
                f"{files['points']} itself; --recon must name the reconstructions, not --gt"
            )


def evaluate_tnt_scenes(
    clouds: Mapping[str, str | os.PathLike],
    gt_root: str | os.PathLike,
    tau: float | None = None,
    refine: bool = False,
    logs: Mapping[str, str | os.PathLike] | None = None,
    on_scene: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Align and score several scenes as the toolbox's ``run.py`` does; every input file is checked before the
    first (slow) evaluation.

    Args:
        clouds: ``{scene: reconstruction .ply}``.
        gt_root: the toolbox's training-data root (module docstring).
        tau: one threshold for every scene (None: :data:`TAU`).
        refine: refine the alignment with :func:`refine_alignment` before scoring.
        logs: ``{scene: .log}`` camera trajectories of reconstructions in their own frame (a user's SfM):
            aligned by :func:`align_trajectory`. Scenes without one are taken to be in the reference COLMAP
            frame and start from ``X_trans.txt``.
        on_scene: called with each row as soon as it is done (progress display).

    Returns:
        One row per scene, in the order of ``clouds``: ``{"scene", "tau", **evaluate_tnt(...)}`` plus
        ``transform`` (``[4, 4]`` reconstruction -> GT, the one scored), ``aligned`` (``"trans"`` or
        ``"trajectory"``), ``refined`` and ``curves`` (:func:`pr_curves`).
    """
    gt_root = Path(gt_root)
    if not gt_root.is_dir():
        raise FileNotFoundError(
            f"{gt_root}: Tanks and Temples ground-truth root not found (expected "
            f"{{scene}}/{{scene}}.ply, .json and _trans.txt)"
        )
    if not clouds:
        raise ValueError("no scenes to evaluate")
    clouds = {scene: Path(path) for scene, path in clouds.items()}
    logs = {scene: Path(path) for scene, path in (logs or {}).items()}
    taus = {scene: _scene_tau(scene, tau) for scene in clouds}
    _check_inputs(clouds, gt_root, logs)
    rows = []
    for scene, path in clouds.items():
        files = tnt_gt_files(gt_root, scene)
        crop, transform = read_crop(files["crop"]), read_transform(files["trans"])
        # the GT is cropped once: every ICP step and the scoring crop it with the same volume
        gt = np.asarray(crop.crop_point_cloud(_cloud(read_points(files["points"], "ground truth"))).points)
        points = read_points(path, "reconstruction")
        finite = np.isfinite(points).all(axis=1)
        points = points if finite.all() else points[finite]
        if scene in logs:
            mapping = read_mapping(files["mapping"]) if _log_length(logs[scene]) > _MAX_LOG_POSES else None
            try:
                transform = align_trajectory(
                    read_log(logs[scene]), read_log(files["trajectory"]), transform, mapping
                )
            except ValueError as err:
                raise MVSFormatError.at(logs[scene], str(err)) from None
        if refine:
            transform = refine_alignment(points, gt, taus[scene], crop, transform)
        try:
            d_recon, d_gt, _ = tnt_distances(points, gt, taus[scene], crop, transform)
        except ValueError as err:
            frame = "its camera log" if scene in logs else f"the frame of {files['trans'].name}"
            raise MVSFormatError.at(path, f"{err} (is it in {frame}?)") from None
        rows.append(
            {
                "scene": scene,
                "tau": taus[scene],
                **_scores(d_recon, d_gt, taus[scene]),
                "n_points": len(d_recon),
                "n_gt": len(d_gt),
                "n_nan_dropped": int((~finite).sum()),
                "transform": transform,
                "aligned": "trajectory" if scene in logs else "trans",
                "refined": refine,
                "curves": pr_curves(d_recon, d_gt, taus[scene]),
            }
        )
        if on_scene is not None:
            on_scene(rows[-1])
    return rows


def _log_length(path: Path) -> int:
    """Poses in a camera log (5 non-empty lines each), without parsing them."""
    with open(path, "rb") as f:
        return sum(1 for line in f if line.strip()) // 5


def _table(rows: Sequence[Mapping], digits: int) -> list[list[str]]:
    """Header, one line per scene and the mean line (precision, recall, F in %; counts empty in the mean)."""
    header = ["scene", "tau", "precision_pct", "recall_pct", "fscore_pct", "n_points", "n_gt"]
    lines = [header]
    for r in rows:
        lines.append(
            [
                r["scene"],
                f"{r['tau']:g}",
                *(f"{100 * r[k]:.{digits}f}" for k in _SCORE_KEYS),
                str(r["n_points"]),
                str(r["n_gt"]),
            ]
        )
    lines.append(
        ["mean", "", *(f"{100 * np.mean([r[k] for r in rows]):.{digits}f}" for k in _SCORE_KEYS), "", ""]
    )
    return lines


def format_tnt_markdown(rows: Sequence[Mapping]) -> str:
    """The per-scene rows and the mean row as a markdown table (%, 2 decimals)."""
    header, *body = _table(rows, 2)
    lines = [header, ["---:"] * len(header), *body]
    return "".join(f"| {' | '.join(line)} |\n" for line in lines)


def scene_outputs(scene: str, tau: float) -> dict[str, str]:
    """File names of a scene's outputs beside the scores: the toolbox's curve files and plot name, and the
    transform the scene was scored with."""
    return {
        "precision": f"{scene}.precision.txt",
        "recall": f"{scene}.recall.txt",
        "plot": f"PR_{scene}_@d_th_0_{int(tau * 10000):04d}.png",  # the toolbox's "%04d" % (τ * 1e4)
        "transform": f"{scene}_refined_trans.txt",
    }


def _plot_png(scene: str, row: Mapping) -> bytes:
    """The toolbox's precision / recall figure: cumulative shares (%) against distance up to 5τ, τ dashed."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    edges, precision, recall = row["curves"]
    figure = Figure(figsize=(8, 5))
    FigureCanvasAgg(figure)
    ax = figure.add_subplot()
    ax.plot(edges[1:], 100 * precision, c="red", lw=2, label="precision")
    ax.plot(edges[1:], 100 * recall, c="blue", lw=2, label="recall")
    ax.axvline(row["tau"], c="black", ls="--", lw=2)
    ax.set(
        xlim=(0, row["tau"] * _PLOT_STRETCH),
        ylim=(0, 100),
        xlabel="distance (GT units, metres)",
        ylabel="points within the distance (%)",
        title=f"Precision and recall: {scene}, {100 * row['fscore']:.2f} F-score",
    )
    ax.grid(True)
    ax.legend(loc="lower right")
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", bbox_inches="tight")
    return buffer.getvalue()


def _text(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.savetxt(buffer, array)
    return buffer.getvalue()


def write_tnt_scores(rows: Sequence[Mapping], out: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``tnt_scores.csv`` (%, 4 decimals) and ``tnt_scores.md`` into ``out``, atomically, and beside
    them per scene (:func:`scene_outputs`) the cumulative precision and recall (the toolbox's
    ``.precision.txt`` / ``.recall.txt``), their plot and, when the alignment was not ``X_trans.txt`` as
    given, the transform that was scored. Rows without ``curves`` (from :func:`evaluate_tnt` alone) get the
    tables only."""
    out = Path(out)
    links = []
    for row in rows:
        if "curves" not in row:
            continue
        names = scene_outputs(row["scene"], row["tau"])
        atomic_write(out / names["precision"], _text(row["curves"][1]))
        atomic_write(out / names["recall"], _text(row["curves"][2]))
        atomic_write(out / names["plot"], _plot_png(row["scene"], row))
        parts = [f"[precision / recall curves]({names['plot']})"]
        if row["refined"] or row["aligned"] != "trans":
            atomic_write(out / names["transform"], _text(row["transform"]))
            how = {"trans": "_trans.txt", "trajectory": "camera-log RANSAC"}[row["aligned"]]
            refined = ", ICP-refined" if row["refined"] else ""
            parts.append(f"[transform]({names['transform']}) ({how}{refined})")
        links.append(f"- {row['scene']}: {', '.join(parts)}\n")
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(_table(rows, 4))
    paths = out / "tnt_scores.csv", out / "tnt_scores.md"
    atomic_write(paths[0], buffer.getvalue().encode())
    atomic_write(paths[1], (format_tnt_markdown(rows) + ("\n" + "".join(links) if links else "")).encode())
    return paths


# --- the online submission
def _log_bytes(extrinsics: Sequence[np.ndarray], what: str) -> bytes:
    """The redwood ``.log`` trajectory of world -> camera ``extrinsics``, as open3d writes it: per view the
    line ``i i i+1`` and the 4x4 camera-to-world pose (the toolbox's reader ignores the metadata line)."""
    params = []
    for i, extrinsic in enumerate(extrinsics):
        extrinsic = np.asarray(extrinsic, dtype=np.float64)
        if extrinsic.shape != (4, 4):
            raise ValueError(f"{what}: extrinsic {i} is {extrinsic.shape}, expected 4x4")
        p = o3d.camera.PinholeCameraParameters()
        p.extrinsic = extrinsic
        params.append(p)
    trajectory = o3d.camera.PinholeCameraTrajectory()
    trajectory.parameters = params
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "trajectory.log"  # open3d picks the format from the suffix
        if not o3d.io.write_pinhole_camera_trajectory(str(path), trajectory):
            raise OSError(f"{what}: could not write the camera log")
        return path.read_bytes()


def write_log(path: str | os.PathLike, extrinsics: Sequence[np.ndarray]) -> None:
    """The camera log of a submission (:func:`_log_bytes`) from world -> camera ``extrinsics`` in the order of
    the views. Written atomically."""
    atomic_write(path, _log_bytes(extrinsics, os.fspath(path)))


def select_scenes(names: Iterable[str] | None) -> list[str]:
    """Scene names of the online benchmark; the group names ``intermediate`` and ``advanced`` stand for their
    scenes, None for both groups."""
    chosen: list[str] = []
    for name in ["intermediate", "advanced"] if names is None else names:
        if name not in TNT_SCENES and not any(name in group for group in TNT_SCENES.values()):
            known = "; ".join(f"{g}: {', '.join(s)}" for g, s in TNT_SCENES.items())
            raise ValueError(f"unknown Tanks and Temples scene {name!r} ({known})")
        chosen += [s for s in TNT_SCENES.get(name, (name,)) if s not in chosen]
    return chosen


_PLY_SIZES = {
    "char": 1,
    "uchar": 1,
    "int8": 1,
    "uint8": 1,
    "short": 2,
    "ushort": 2,
    "int16": 2,
    "uint16": 2,
    "int": 4,
    "uint": 4,
    "int32": 4,
    "uint32": 4,
    "float": 4,
    "float32": 4,
    "double": 8,
    "float64": 8,
}


def ply_vertex_count(path: str | os.PathLike) -> int:
    """The vertex count a PLY header declares; for a binary file without list properties the file size is
    checked against it (a truncated upload is only rejected online, hours later).

    Raises:
        MVSFormatError: not a PLY file, no vertices, or shorter or longer than its header says.
    """
    path = Path(path)
    with open(path, "rb") as f:
        if f.readline().rstrip(b"\r\n") != b"ply":
            raise MVSFormatError.at(path, "not a PLY file (it does not start with 'ply')")
        fmt, elements, sized = None, [], True  # elements: [name, count, bytes per item]
        while (line := f.readline()) and line.strip() != b"end_header":
            words = line.decode("ascii", "replace").split()
            if words[:1] == ["format"] and len(words) > 1:
                fmt = words[1]
            elif words[:1] == ["element"] and len(words) == 3 and words[2].isdigit():
                elements.append([words[1], int(words[2]), 0])
            elif words[:1] == ["property"] and elements:
                sized &= words[1:2] != ["list"] and len(words) == 3 and words[1] in _PLY_SIZES
                elements[-1][2] += _PLY_SIZES.get(words[1], 0)
        if not line:
            raise MVSFormatError.at(path, "PLY header has no 'end_header' line")
        header_end = f.tell()
    vertices = next((count for name, count, _ in elements if name == "vertex"), 0)
    if vertices == 0:
        raise MVSFormatError.at(path, "the PLY file has no points")
    if fmt in ("binary_little_endian", "binary_big_endian") and sized:
        expected = header_end + sum(count * size for _, count, size in elements)
        actual = path.stat().st_size
        if actual != expected:
            raise MVSFormatError.at(
                path,
                f"{actual} bytes, but its header declares {vertices} vertices "
                f"({expected} bytes): truncated or corrupt",
            )
    return vertices


def scene_extrinsics(folder: str | os.PathLike) -> list[np.ndarray]:
    """The world -> camera extrinsics of a ``gcmvs.test`` scene folder (``cams/{v:08d}_cam.txt``) for every
    view its ``pair.txt`` names, in id order. The toolbox pairs the log's poses with the reference trajectory
    by position, so the ids must be 0..N-1 and every view needs its camera."""
    folder = Path(folder)
    pairs = read_pair(folder / "pair.txt")
    views = sorted(set(pairs) | {s for sources in pairs.values() for s, _ in sources})
    if views != list(range(len(views))):
        gaps = sorted(set(range(max(views) + 1)) - set(views))[:5]
        raise MVSFormatError.at(
            folder / "pair.txt",
            f"view ids are not 0..{len(views) - 1} (e.g. "
            f"{', '.join(map(str, gaps))} absent): the log needs "
            f"one pose per image, in image order",
        )
    cams = [folder / "cams" / f"{v:08d}_cam.txt" for v in views]
    for v, cam in zip(views, cams, strict=True):
        require_file(cam, f"camera of view {v} (the log needs a pose for every view of pair.txt)")
    return [read_cam(cam).extrinsic for cam in cams]


def _scene_folder(depth_root: Path, scene: str) -> Path | None:
    """Where ``gcmvs.test`` put the scene: ``{group}/{scene}`` (``scenes=tnt``) or ``{scene}``."""
    groups = [g for g, scenes in TNT_SCENES.items() if scene in scenes]
    candidates = [depth_root / g / scene for g in groups] + [depth_root / scene]
    return next((p for p in candidates if p.is_dir()), None)


def package_submission(
    clouds: Mapping[str, Path],
    depth_root: str | os.PathLike,
    out: str | os.PathLike,
    scenes: Sequence[str],
    overwrite: bool = False,
    on_scene: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Write ``out/{scene}.ply`` (a copy of the fused cloud) and ``out/{scene}.log`` (:func:`write_log` of
    :func:`scene_extrinsics`) for each scene. Everything is checked before anything is written; files that
    already hold the same content are left alone.

    Args:
        clouds: ``{scene: fused .ply}`` (:func:`find_clouds`).
        depth_root: the ``gcmvs.test`` out_dir (``{group}/{scene}/`` or ``{scene}/``: cams/, pair.txt).
        out: the submission folder (created).
        scenes: the scenes to package (:func:`select_scenes`).
        overwrite: replace files of ``out`` that differ; otherwise that is an error.
        on_scene: called with each row once its files are written.

    Returns:
        Per scene ``scene``, ``n_points``, ``n_views``, ``ply`` and ``log`` (``"written"`` or
        ``"unchanged"``).

    Raises:
        FileNotFoundError: scenes without a fused cloud or a test folder (all listed at once).
        FileExistsError: ``out`` holds different files of these scenes and ``overwrite`` is False.
    """
    depth_root, out = Path(depth_root), Path(out)
    if not depth_root.is_dir():
        raise FileNotFoundError(f"{depth_root}: gcmvs.test output folder not found")
    folders = {s: _scene_folder(depth_root, s) for s in scenes}
    no_cloud = [s for s in scenes if s not in clouds]
    no_folder = [s for s in scenes if folders[s] is None]
    if no_cloud or no_folder:
        why = [f"no fused SCENE.ply for {', '.join(no_cloud)}"] if no_cloud else []
        where = f"{depth_root}/{{intermediate,advanced}}/SCENE or {depth_root}/SCENE"
        why += [f"no gcmvs.test folder {where} for {', '.join(no_folder)}"] if no_folder else []
        raise FileNotFoundError(
            f"{len(set(no_cloud + no_folder))} of {len(scenes)} scene(s) missing for the "
            f"submission: {'; '.join(why)}"
        )
    plan = []
    for scene in scenes:
        ply, log = out / f"{scene}.ply", out / f"{scene}.log"
        extrinsics = scene_extrinsics(folders[scene])
        plan.append(
            (
                scene,
                ply,
                log,
                ply_vertex_count(clouds[scene]),
                len(extrinsics),
                _log_bytes(extrinsics, os.fspath(log)),
            )
        )
    same_ply = {
        scene: ply.is_file() and filecmp.cmp(clouds[scene], ply, shallow=False) for scene, ply, *_ in plan
    }
    same_log = {scene: log.is_file() and log.read_bytes() == text for scene, _, log, *_, text in plan}
    conflicts = [
        p.name
        for scene, ply, log, *_ in plan
        for p, same in ((ply, same_ply[scene]), (log, same_log[scene]))
        if p.exists() and not same
    ]
    if conflicts and not overwrite:
        raise FileExistsError(
            f"{out}: {', '.join(conflicts)} already exist with other content; pass "
            f"--overwrite to replace them"
        )
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for scene, ply, log, n_points, n_views, text in plan:
        if not same_ply[scene]:
            atomic_write(ply, clouds[scene].read_bytes())
        if not same_log[scene]:
            atomic_write(log, text)
        rows.append(
            {
                "scene": scene,
                "n_points": n_points,
                "n_views": n_views,
                "ply": "unchanged" if same_ply[scene] else "written",
                "log": "unchanged" if same_log[scene] else "written",
            }
        )
        if on_scene is not None:
            on_scene(rows[-1])
    return rows
