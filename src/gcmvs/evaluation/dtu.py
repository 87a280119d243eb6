"""DTU point-cloud evaluation: accuracy, completeness and overall (mm), as the official MATLAB code scores.

The protocol (``PointCompareMain.m``, ``MaxDistCP.m``, ``reducePts_haa.m``, ``ComputeStat_web.m``):

1. the reconstruction is thinned to a minimum point spacing of 0.2 mm by the greedy random-order reduction
   (:func:`reduce_points`); the STL ground truth is already thinned and is used as it is;
2. accuracy = mean distance from the reconstructed points inside the observation mask to the STL points;
3. completeness = mean distance from the STL points above the ground plane to the (thinned) reconstruction;
4. distances of 20 mm or more are **dropped**, not capped; overall = (accuracy + completeness) / 2, and over
   scans: mean accuracy, mean completeness, and their average.

MATLAB finds the neighbours block-wise (60 mm cubes tiled from ``BB[0]``, targets searched in the cube
enlarged by 60 mm; points outside the tiling get 60 mm). Every neighbour closer than 20 mm lies in the
enlarged cube, so for the distances that count this is the exact nearest neighbour: we query exactly (k = 1,
``scipy.spatial.cKDTree``, the search bounded at ``max_dist``: farther distances are dropped anyway) and keep
the tiling only as a mask. That holds for ``max_dist`` up to the 60 mm block size.

Ground truth layout under the evaluation root (``SampleSet/MVS Data`` with ``Points/`` added)::

    Points/stl/stl{scan:03d}_total.ply    STL points
    ObsMask/ObsMask{scan}_10.mat          ObsMask [nx, ny, nz] logical, BB [2, 3] (min; max corner), Res
    ObsMask/Plane{scan}.mat               P [4, 1]: a point x is above the plane when P · [x; 1] > 0

Reconstructions are named as the MVSNet-family MATLAB driver reads them: ``mvsnet{scan:03d}_l3.ply``.
"""

from __future__ import annotations

import csv
import glob
import io
import math
import os
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io
from scipy.spatial import cKDTree

from gcmvs.atomic import atomic_write
from gcmvs.data.errors import MVSFormatError
from gcmvs.data.io import read_ply_points

__all__ = [
    "BLOCK_MM",
    "RECON_NAME",
    "SCORE_KEYS",
    "DTUGroundTruth",
    "dtu_gt_files",
    "evaluate_dtu",
    "evaluate_dtu_scans",
    "find_reconstructions",
    "format_scores_markdown",
    "load_dtu_gt",
    "mean_scores",
    "nn_distances",
    "points_in_blocks",
    "points_in_mask",
    "read_points",
    "reduce_points",
    "require_file",
    "reduction_index",
    "write_scores_csv",
    "write_scores_markdown",
]

RECON_NAME = "mvsnet{scan:03d}_l3.ply"
BLOCK_MM = 60.0  # MaxDistCP's block size (and the distance it gives unmatched points)
SCORE_KEYS = ("acc", "comp", "overall", "n_points", "n_points_in_mask", "n_gt_above_plane", "n_nan_dropped")
_REDUCE_CHUNK = 1 << 21  # points per reduction chunk
_MAX_PAIRS = 1 << 25  # neighbour pairs per reduction step: ~40 B each at the peak, so ~1.3 GB
_CELL_HASH = np.array([0x9E3779B1, 0x85EBCA77, 1], np.int64)  # cell (i, j, k) -> i·a + j·b + k (wraps)
_MIN_SLAB = 100_000  # fewest points per parallel neighbour search


# --- the 0.2 mm reduction
# numpy reduces and broadcasts an [N, 3] array along its short axis ~8x slower than it walks one column, so
# the per-axis work below goes column by column (the same arithmetic per element)
def _axis_ranges(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis minimum and maximum of [N, 3] points (N ≥ 1), as two [3] arrays."""
    cols = points.T
    return np.array([c.min() for c in cols]), np.array([c.max() for c in cols])


def _check_points(points: np.ndarray, what: str) -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{what}: expected points of shape [N, 3], got {points.shape}")
    return np.ascontiguousarray(points, dtype=np.float64)


def _greedy_on_pairs(n: int, first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Greedy independent set of ``n`` points, given the neighbour pairs oriented by visiting order.

    A point is kept unless a kept point visited before it is its neighbour. Resolved in rounds instead of a
    loop over points: every undecided point without an undecided earlier neighbour is kept, then the undecided
    neighbours of kept points are dropped. The earliest undecided point is always kept, so this ends; with a
    random visiting order it takes O(log n) rounds.

    Args:
        n: number of points.
        first, second: [P] int neighbour pairs, ``first`` visited before ``second``.

    Returns:
        [n] bool, True for kept points.
    """
    undecided = np.ones(n, bool)
    kept = np.zeros(n, bool)
    while first.size:
        blocked = np.zeros(n, bool)
        blocked[second] = True
        kept |= undecided & ~blocked
        undecided &= ~kept
        undecided[second[kept[first]]] = False
        live = undecided[first] & undecided[second]
        first, second = first[live], second[live]
    return kept | undecided


def _neighbour_pairs(points: np.ndarray, radius: float, workers: int) -> tuple[np.ndarray, np.ndarray]:
    """All pairs of ``points`` [N, 3] at distance ≤ ``radius``, as two [P] int64 index arrays.

    The points are cut into slabs along their longest axis, searched in parallel threads (cKDTree releases
    the GIL). A slab's search also covers the next ``radius`` beyond it, and it keeps the pairs whose lower
    coordinate lies in the slab, so every pair is found exactly once.
    """
    if len(points) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    slabs = max(1, min(workers, len(points) // _MIN_SLAB))
    low, high = _axis_ranges(points)
    x = points[:, np.argmax(high - low)]
    edges = np.quantile(x, np.linspace(0, 1, slabs + 1)[1:-1])
    lows, highs = np.r_[-np.inf, edges], np.r_[edges, np.inf]

    def search(slab: int) -> np.ndarray:
        idx = np.flatnonzero((x >= lows[slab]) & (x < highs[slab] + radius))
        pairs = idx[_kd_tree(points[idx]).query_pairs(radius, output_type="ndarray")]
        return pairs[np.minimum(x[pairs[:, 0]], x[pairs[:, 1]]) < highs[slab]]

    with ThreadPoolExecutor(slabs) as pool:
        pairs = np.concatenate(list(pool.map(search, range(slabs))))
    return pairs[:, 0], pairs[:, 1]


def _pair_bound(points: np.ndarray, radius: float, limit: int) -> int:
    """An upper bound on the number of pairs of ``points`` [N, 3] within ``radius``, in O(N) time and memory
    (no pair is enumerated); the cheaper, looser one when that is at most ``limit``.

    Two points within ``radius`` lie in the same or adjacent cells of a grid of side ``radius`` (widened by
    1e-6 so that rounding cannot put them two cells apart), so the pairs are at most half the sum over the
    points of the other points in their 3 × 3 × 3 cells. With ``n`` points per cell and
    ``n·m ≤ (n² + m²) / 2`` that is at most (27 Σ n² - N) / 2, which needs no neighbour look-up and suffices
    for ordinary clouds. Cells are told apart by a hash (:data:`_CELL_HASH`); a collision merges cells and so
    only raises the bounds.
    """
    n = len(points)
    if n * (n - 1) // 2 <= limit:
        return n * (n - 1) // 2
    low, _ = _axis_ranges(points)
    side = radius * (1 + 1e-6)
    keys = sum(
        np.minimum(np.floor((col - lo) / side), 2.0**40).astype(np.int64) * mult
        for col, lo, mult in zip(points.T, low, _CELL_HASH, strict=True)
    )
    keys, counts = np.unique(keys, return_counts=True)
    loose = int(27 * counts @ counts - n) // 2
    if loose <= limit:
        return loose
    # 8-16 buckets per cell: a look-up lands in another cell's bucket about once in 8-16
    mask = max(1 << (8 * len(keys)).bit_length(), 1 << 10) - 1
    table = np.bincount(keys & mask, weights=counts, minlength=mask + 1)  # float64: exact below 2^53
    around = sum(
        table[(keys + (np.array([di, dj, dk]) @ _CELL_HASH)) & mask]
        for di in (-1, 0, 1)
        for dj in (-1, 0, 1)
        for dk in (-1, 0, 1)
    )
    return int(counts @ around - n) // 2


def _visiting_prefix(
    points: np.ndarray, by_rank: np.ndarray, bound: int, radius: float, max_pairs: int
) -> np.ndarray:
    """The first points of ``by_rank`` whose pairs within ``radius`` are at most ``max_pairs`` by
    :func:`_pair_bound`.

    Args:
        points: [N, 3] points.
        by_rank: [S] int indices into ``points``, in visiting order.
        bound: :func:`_pair_bound` of all of ``by_rank``.
        radius, max_pairs: as :func:`_pair_bound`.

    Returns:
        [S'] int, a prefix of ``by_rank`` (at least one point, which has no pair).
    """
    size = len(by_rank)
    while bound > max_pairs:
        # the points come in random order, so a prefix's pairs grow as its size squared: aim a little below
        size = max(1, min(size - 1, int(0.9 * size * math.sqrt(max_pairs / bound))))
        bound = _pair_bound(points[by_rank[:size]], radius, max_pairs)
    return by_rank[:size]


def reduction_index(
    points: np.ndarray,
    min_dist: float = 0.2,
    seed: int = 0,
    chunk: int = _REDUCE_CHUNK,
    workers: int | None = None,
    max_pairs: int = _MAX_PAIRS,
) -> np.ndarray:
    """Indices of the points that DTU's greedy minimum-spacing reduction (``reducePts_haa.m``) keeps.

    The points are visited in the order ``np.random.default_rng(seed).permutation(N)``; a point is kept unless
    a point kept before it lies within ``min_dist`` (distance ≤ ``min_dist``). So kept points are more than
    ``min_dist`` apart, and every dropped point has a kept point within ``min_dist``. The visiting order is
    cut into steps of at most ``chunk`` points: a step's points are first checked against a KD-tree of the
    points kept so far, then its survivors are resolved among themselves (:func:`_greedy_on_pairs`). Where
    the survivors may have more than ``max_pairs`` neighbour pairs (:func:`_pair_bound`: a cluster of
    coincident points, or simply many points within ``min_dist``), the step is cut to its first survivors in
    visiting order with at most ``max_pairs / 16`` (:func:`_visiting_prefix`), and the next step starts after
    them. Cutting the order anywhere gives the same result, so memory is O(N + max_pairs) whatever the
    density.

    Args:
        points: [N, 3] finite points.
        min_dist: minimum spacing, > 0.
        seed: seed of the visiting order.
        chunk: most points per step (the result does not depend on it).
        workers: threads of the neighbour search (None: one per CPU); the result does not depend on it.
        max_pairs: most neighbour pairs per step (memory knob; the result does not depend on it).

    Returns:
        [K] int64 indices into ``points``, ascending.
    """
    points = _check_points(points, "reduce_points")
    if not (math.isfinite(min_dist) and min_dist > 0):
        raise ValueError(f"reduce_points: min_dist must be positive and finite, got {min_dist}")
    if not np.isfinite(points).all():
        raise ValueError("reduce_points: points must be finite (drop NaN/inf first)")
    order = np.random.default_rng(seed).permutation(len(points))
    rank = np.empty(len(points), np.int64)
    rank[order] = np.arange(len(points))
    workers = workers or os.cpu_count() or 1
    kept: list[np.ndarray] = []
    tree = None
    # query() takes a strict bound; widen it a little and test "≤ min_dist" as query_pairs does
    bound = min_dist * (1 + 1e-6)
    start = 0
    while start < len(order):
        stop = min(start + chunk, len(order))
        # searched in file order, not visiting order: fused clouds come view by view in pixel order, and
        # that locality makes the trees faster to build and search
        in_step = np.zeros(len(points), bool)
        in_step[order[start:stop]] = True
        idx = np.flatnonzero(in_step)
        if tree is not None:
            dist, _ = tree.query(points[idx], k=1, distance_upper_bound=bound, workers=-1)
            idx = idx[dist > min_dist]
        step = points if len(idx) == len(points) else points[idx]  # one step for the whole cloud: no copy
        pairs = _pair_bound(step, min_dist, max_pairs)
        if pairs > max_pairs:
            # dense: a small first step, whose kept points then remove most of the dense points from the
            # next step before their pairs are enumerated (the slow part, ~0.1 µs per pair)
            by_rank = idx[np.argsort(rank[idx])]
            idx = _visiting_prefix(points, by_rank, pairs, min_dist, max_pairs // 16)
            stop = rank[idx[-1]] + 1
            idx = np.sort(idx)
            step = points[idx]
        a, b = _neighbour_pairs(step, min_dist, workers)
        swap = rank[idx[a]] > rank[idx[b]]
        kept.append(idx[_greedy_on_pairs(len(idx), np.where(swap, b, a), np.where(swap, a, b))])
        start = stop
        if start < len(order):
            tree = _kd_tree(points[np.concatenate(kept)])
    return np.sort(np.concatenate(kept)) if kept else np.zeros(0, np.int64)


def reduce_points(points: np.ndarray, min_dist: float = 0.2, seed: int = 0) -> np.ndarray:
    """DTU's greedy random-order minimum-spacing reduction (see :func:`reduction_index`).

    Args:
        points: [N, 3] finite points (any float dtype; computed in float64).
        min_dist: minimum spacing, > 0 (DTU: 0.2 mm).
        seed: seed of the visiting order (MATLAB's ``randperm`` is unseeded; fix it for reproducible scores).

    Returns:
        [K, 3] float64 kept points, in their input order.
    """
    points = _check_points(points, "reduce_points")
    return points[reduction_index(points, min_dist, seed)]


# --- ground truth and reconstructions
@dataclass(frozen=True)
class DTUGroundTruth:
    """The evaluation ground truth of one DTU scan.

    Attributes:
        stl: [M, 3] float64 STL points (already reduced to 0.2 mm).
        obs_mask: [nx, ny, nz] bool observation mask; voxel (i, j, k) is centred at
            ``bb[0] + res · (i, j, k)``.
        bb: [2, 3] float64 bounding box, rows min and max corner.
        res: voxel size of ``obs_mask``.
        plane: [4] float64 ground plane, a point x is above it when ``plane · [x; 1] > 0``.
    """

    stl: np.ndarray
    obs_mask: np.ndarray
    bb: np.ndarray
    res: float
    plane: np.ndarray


def dtu_gt_files(gt_root: str | os.PathLike, scan: int) -> tuple[Path, Path, Path]:
    """The STL, ObsMask and Plane files of ``scan`` under ``gt_root`` (which need not exist)."""
    root = Path(gt_root)
    return (
        root / "Points" / "stl" / f"stl{scan:03d}_total.ply",
        root / "ObsMask" / f"ObsMask{scan}_10.mat",
        root / "ObsMask" / f"Plane{scan}.mat",
    )


def require_file(path: Path, what: str) -> None:
    """A clear FileNotFoundError naming ``path`` and what it should have been."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: {what} not found")


def read_points(path: str | os.PathLike, what: str = "point cloud") -> np.ndarray:
    """The vertices of a PLY file as [N, 3] float64 (N ≥ 1, finite), checked against its header
    (:func:`gcmvs.data.io.read_ply_points`: a truncated or corrupt file is refused, not read as zeros);
    errors name the file."""
    path = Path(path)
    require_file(path, what)
    return read_ply_points(path, what)


def _load_mat(path: Path, names: Sequence[str], what: str) -> dict[str, np.ndarray]:
    require_file(path, what)
    try:
        data = scipy.io.loadmat(path)
    except Exception as err:  # scipy raises assorted types for corrupt files (MatReadError, IndexError, ...)
        raise MVSFormatError.at(path, f"{what}: not a readable MATLAB file ({err})") from None
    missing = [n for n in names if n not in data]
    if missing:
        present = ", ".join(k for k in data if not k.startswith("__")) or "none"
        raise MVSFormatError.at(path, f"{what}: no variable {', '.join(missing)} (variables: {present})")
    return {n: np.asarray(data[n]) for n in names}


def _check_obs_mask(path: Path, mask: np.ndarray, bb: np.ndarray, res: np.ndarray) -> tuple[np.ndarray, ...]:
    if mask.ndim != 3 or 0 in mask.shape:
        raise MVSFormatError.at(
            path, f"ObsMask must be a 3-D voxel grid [nx, ny, nz], got shape {mask.shape}"
        )
    if mask.dtype != bool and not np.issubdtype(mask.dtype, np.integer):
        raise MVSFormatError.at(path, f"ObsMask must be logical or integer, got {mask.dtype}")
    if bb.shape != (2, 3) or not np.issubdtype(bb.dtype, np.number) or not np.isfinite(bb).all():
        raise MVSFormatError.at(
            path, f"BB must be 2x3 finite numbers (min; max corner), got shape {bb.shape}"
        )
    if not (bb[1] > bb[0]).all():
        raise MVSFormatError.at(
            path, f"BB's second row (max corner) must exceed its first, got {bb.tolist()}"
        )
    if res.size != 1 or not np.issubdtype(res.dtype, np.number) or not (np.isfinite(res) & (res > 0)).all():
        raise MVSFormatError.at(path, f"Res must be one positive number, got {res.ravel().tolist()}")
    return mask.astype(bool), bb.astype(np.float64), float(res.ravel()[0])


def load_dtu_gt(gt_root: str | os.PathLike, scan: int) -> DTUGroundTruth:
    """Read and check the ground truth of ``scan`` (see :func:`dtu_gt_files` for the files).

    Raises:
        FileNotFoundError: a file is missing.
        MVSFormatError: a file is unreadable or holds the wrong content (message names the file).
    """
    stl_path, mask_path, plane_path = dtu_gt_files(gt_root, scan)
    stl = read_points(stl_path, "STL ground truth")
    m = _load_mat(mask_path, ("ObsMask", "BB", "Res"), "observation mask")
    mask, bb, res = _check_obs_mask(mask_path, m["ObsMask"], m["BB"], m["Res"])
    plane = _load_mat(plane_path, ("P",), "ground plane")["P"]
    if plane.size != 4 or not np.issubdtype(plane.dtype, np.number) or not np.isfinite(plane).all():
        raise MVSFormatError.at(
            plane_path, f"P must be 4 finite numbers, got shape {plane.shape} ({plane.dtype})"
        )
    return DTUGroundTruth(stl, mask, bb, res, plane.astype(np.float64).ravel())


def find_reconstructions(recon: str | os.PathLike, scans: Iterable[int] | None = None) -> dict[int, Path]:
    """``{scan: reconstruction file}`` from a folder of ``mvsnet{scan:03d}_l3.ply`` files or a glob of them.

    Args:
        recon: a folder, or a glob pattern (``*``, ``?``, ``[``) whose matches are named ``mvsnetNNN_l3.ply``.
        scans: the scans to evaluate; None: every scan found.

    Raises:
        FileNotFoundError: a requested scan has no file, or nothing was found.
        ValueError: a glob match is not named like a reconstruction, or two matches give one scan.
    """
    recon = os.fspath(recon)
    name = re.compile(r"mvsnet(\d+)_l3\.ply")
    if Path(recon).is_dir():
        if scans is not None:
            found = {s: Path(recon) / RECON_NAME.format(scan=s) for s in scans}
            for s, path in found.items():
                require_file(path, f"reconstruction of scan {s}")
            return found
        matches = [p for p in Path(recon).iterdir() if name.fullmatch(p.name)]
    elif glob.has_magic(recon):
        matches = [Path(p) for p in sorted(glob.glob(recon)) if Path(p).is_file()]
    else:
        raise FileNotFoundError(f"{recon}: reconstruction folder not found (and it is not a glob pattern)")
    found = {}
    for path in matches:
        hit = name.fullmatch(path.name)
        if hit is None:
            raise ValueError(
                f"{path}: matched {recon!r} but is not named {RECON_NAME.format(scan=1)!r} and "
                f"so gives no scan number"
            )
        scan = int(hit.group(1))
        if scan in found:
            raise ValueError(f"{path} and {found[scan]}: two reconstructions of scan {scan}")
        found[scan] = path
    if scans is not None:
        missing = sorted(set(scans) - set(found))
        if missing:
            raise FileNotFoundError(
                f"{recon}: no reconstruction of scan(s) {', '.join(map(str, missing))} "
                f"(expected files named {RECON_NAME.format(scan=missing[0])!r})"
            )
        return {s: found[s] for s in scans}
    if not found:
        raise FileNotFoundError(f"{recon}: no reconstructions named {RECON_NAME.format(scan=1)!r} and alike")
    return dict(sorted(found.items()))


# --- masks and distances
def points_in_mask(points: np.ndarray, obs_mask: np.ndarray, bb: np.ndarray, res: float) -> np.ndarray:
    """[N] bool: the points whose voxel is inside the grid and set in ``obs_mask``.

    The voxel is MATLAB's ``round((p - BB(1,:)) / Res + 1)`` (1-based, halves rounded away from zero),
    i.e. ``floor((p - bb[0]) / res + 0.5)`` 0-based; numpy's ``rint`` would round halves to even.
    """
    inside = np.ones(len(points), bool)
    flat = np.zeros(len(points), np.int64)  # C-order voxel index into obs_mask
    for col, low, size in zip(points.T, bb[0], obs_mask.shape, strict=True):
        voxel = np.floor((col - low) / res + 0.5)
        inside &= (voxel >= 0) & (voxel < size)
        flat *= size
        flat += np.where(inside, voxel, 0).astype(np.int64)
    return inside & np.ravel(obs_mask)[flat]


def points_in_blocks(points: np.ndarray, bb: np.ndarray, block: float = BLOCK_MM) -> np.ndarray:
    """[N] bool: the points inside MaxDistCP's block tiling, ``floor((BB2 - BB1) / block) + 1`` cubes per axis
    from ``bb[0]``; MATLAB gives the others the distance ``block``, which the 20 mm rule drops."""
    extent = (np.floor((bb[1] - bb[0]) / block) + 1) * block
    inside = np.ones(len(points), bool)
    for col, low, size in zip(points.T, bb[0], extent, strict=True):
        rel = col - low
        inside &= (rel >= 0) & (rel < size)
    return inside


def _kd_tree(points: np.ndarray) -> cKDTree:
    """KD-tree of [N, 3] points; unbalanced (sliding midpoint) trees build ~1.5x faster than balanced ones
    and search as fast for these near-surface queries. Releases the GIL while building."""
    return cKDTree(points, balanced_tree=False)


def nn_distances(
    source: cKDTree, select: np.ndarray, targets: cKDTree, below: float = math.inf
) -> np.ndarray:
    """Distance from each selected point of ``source`` to its nearest point of ``targets`` (exact, k = 1), or
    inf where that is ``below`` or more.

    The queries are sent in ``source``'s leaf order: consecutive queries then descend the same branches of
    ``targets``, which made the search ~1.7x faster than in file order. The bound stops the search early for
    the far points (outliers, whose distance is dropped anyway): ~25 % faster on a fused cloud.

    Args:
        source: KD-tree of the [N, 3] query points.
        select: [N] bool, the points to query.
        targets: KD-tree of the target points.
        below: distances at least this may come back as inf.

    Returns:
        [S] float64, S = ``select.sum()``, in the order of ``source``'s points.
    """
    order = source.indices[select[source.indices]]
    dist = np.empty(len(source.indices))
    dist[order] = targets.query(source.data[order], k=1, distance_upper_bound=below, workers=-1)[0]
    return dist[select]


def _mean_below(dist: np.ndarray, max_dist: float) -> float:
    """Mean of the distances below ``max_dist`` (the others are outliers, dropped); NaN if none is left."""
    kept = dist[dist < max_dist]
    return float(kept.mean()) if kept.size else math.nan


def evaluate_dtu(
    points: np.ndarray,
    gt: DTUGroundTruth,
    max_dist: float = 20.0,
    downsample: float | None = 0.2,
    seed: int = 0,
) -> dict[str, float | int]:
    """Score one reconstruction against its ground truth (module docstring: the protocol).

    Args:
        points: [N, 3] reconstructed points; NaN/inf points are dropped (and counted).
        gt: the scan's ground truth (:func:`load_dtu_gt`).
        max_dist: distances ≥ this are outliers and dropped from both means (mm), ≤ 60 for MATLAB parity.
        downsample: minimum spacing of the reduction (mm); None or 0: use the points as they are.
        seed: seed of the reduction's visiting order.

    Returns:
        ``acc``, ``comp``, ``overall`` (mm; NaN when nothing is left to average), ``n_points`` (after the
        drop and the reduction), ``n_points_in_mask`` (the points accuracy averages over, before the outlier
        drop), ``n_gt_above_plane`` (the STL points completeness averages over, likewise) and
        ``n_nan_dropped``.

    Raises:
        ValueError: no finite point, or bad arguments.
    """
    points = _check_points(points, "reconstruction")
    if not (math.isfinite(max_dist) and max_dist > 0):
        raise ValueError(f"evaluate_dtu: max_dist must be positive and finite, got {max_dist}")
    n_nan = 0
    if not np.isfinite(points).all():  # the cheap test first: clouds read by read_points are finite
        finite = np.isfinite(points).all(axis=1)
        n_nan = int(len(points) - finite.sum())
        points = points[finite]
    if len(points) == 0:
        raise ValueError(f"reconstruction has no points to evaluate ({n_nan} NaN/inf points dropped)")

    def stl_side() -> tuple[cKDTree, np.ndarray]:
        above = (gt.stl @ gt.plane[:3] + gt.plane[3] > 0) & points_in_blocks(gt.stl, gt.bb)
        return _kd_tree(gt.stl), above

    # the second core works on the STL side while the reduction runs, then on the reconstruction's tree
    # while the mask is tested (the trees release the GIL)
    with ThreadPoolExecutor(1) as pool:
        stl = pool.submit(stl_side)
        if downsample:
            points = reduce_points(points, downsample, seed)
        recon_tree = pool.submit(_kd_tree, points)
        in_mask = points_in_mask(points, gt.obs_mask, gt.bb, gt.res) & points_in_blocks(points, gt.bb)
        (stl_tree, above), recon_tree = stl.result(), recon_tree.result()
    # the bound is widened a little so that the search, not rounding, never decides a distance below max_dist
    below = max_dist * (1 + 1e-6)
    acc = _mean_below(nn_distances(recon_tree, in_mask, stl_tree, below), max_dist)
    comp = _mean_below(nn_distances(stl_tree, above, recon_tree, below), max_dist)
    return {
        "acc": acc,
        "comp": comp,
        "overall": (acc + comp) / 2,
        "n_points": len(points),
        "n_points_in_mask": int(in_mask.sum()),
        "n_gt_above_plane": int(above.sum()),
        "n_nan_dropped": n_nan,
    }


def evaluate_dtu_scans(
    recon: str | os.PathLike | Mapping[int, str | os.PathLike],
    gt_root: str | os.PathLike,
    scans: Iterable[int] | None = None,
    max_dist: float = 20.0,
    downsample: float | None = 0.2,
    seed: int = 0,
    on_scan: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Score several scans; every input file is checked to exist before the first (slow) evaluation.

    Args:
        recon: a folder or glob of ``mvsnet{scan:03d}_l3.ply`` files (:func:`find_reconstructions`), or
            ``{scan: file}``.
        gt_root: the DTU evaluation root (``Points/``, ``ObsMask/``).
        scans: the scans (None: all reconstructions found, or all keys of the mapping).
        max_dist, downsample, seed: as :func:`evaluate_dtu`.
        on_scan: called with each row as soon as it is done (progress display).

    Returns:
        One row per scan, in scan order: ``{"scan": n, **evaluate_dtu(...)}``.
    """
    if not Path(gt_root).is_dir():
        raise FileNotFoundError(
            f"{gt_root}: DTU evaluation root not found (expected a folder with Points/stl and ObsMask)"
        )
    scans = None if scans is None else list(scans)
    if isinstance(recon, Mapping):
        missing = sorted(set(scans or ()) - set(recon))
        if missing:
            raise ValueError(f"no reconstruction given for scan(s) {', '.join(map(str, missing))}")
        paths = {s: Path(recon[s]) for s in (recon if scans is None else scans)}
    else:
        paths = find_reconstructions(recon, scans)
    if not paths:
        raise ValueError("no scans to evaluate")
    for scan, recon_path in paths.items():
        require_file(recon_path, f"reconstruction of scan {scan}")
        for path, what in zip(
            dtu_gt_files(gt_root, scan), ("STL ground truth", "observation mask", "ground plane"), strict=True
        ):
            require_file(path, f"{what} of scan {scan}")
    rows = []
    for scan, path in sorted(paths.items()):
        gt = load_dtu_gt(gt_root, scan)
        try:
            scores = evaluate_dtu(read_points(path, "reconstruction"), gt, max_dist, downsample, seed)
        except ValueError as err:
            if isinstance(err, MVSFormatError):
                raise
            raise MVSFormatError.at(path, str(err)) from None
        rows.append({"scan": scan, **scores})
        if on_scan is not None:
            on_scan(rows[-1])
    return rows


# --- score tables
def mean_scores(rows: Sequence[Mapping]) -> dict[str, float]:
    """The MATLAB summary: mean accuracy and mean completeness over scans, overall = their average."""
    acc = float(np.mean([r["acc"] for r in rows]))
    comp = float(np.mean([r["comp"] for r in rows]))
    return {"acc": acc, "comp": comp, "overall": (acc + comp) / 2}


def _table(rows: Sequence[Mapping], digits: int) -> list[list[str]]:
    """Header, one line per scan and the mean line, as strings (counts left empty in the mean line)."""

    def cell(key: str, value) -> str:
        return str(value) if key.startswith("n_") else f"{value:.{digits}f}"

    mean = mean_scores(rows)
    lines = [["scan", *SCORE_KEYS]]
    # a scan without fused points has NaN scores and no counts (gcmvs.reconstruct): its counts stay empty
    lines += [[str(r["scan"]), *(cell(k, r[k]) if k in r else "" for k in SCORE_KEYS)] for r in rows]
    lines.append(["mean", *(cell(k, mean[k]) if k in mean else "" for k in SCORE_KEYS)])
    return lines


def write_scores_csv(rows: Sequence[Mapping], path: str | os.PathLike) -> None:
    """Write the per-scan rows and the mean row as CSV (distances in mm, 6 decimals), atomically."""
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(_table(rows, 6))
    atomic_write(path, buffer.getvalue().encode())


def format_scores_markdown(rows: Sequence[Mapping]) -> str:
    """The per-scan rows and the mean row as a markdown table (distances in mm, 4 decimals)."""
    header, *body = _table(rows, 4)
    lines = [header, ["---:"] * len(header), *body]
    return "".join(f"| {' | '.join(line)} |\n" for line in lines)


def write_scores_markdown(rows: Sequence[Mapping], path: str | os.PathLike) -> None:
    """Write :func:`format_scores_markdown` to ``path``, atomically."""
    atomic_write(path, format_scores_markdown(rows).encode())
