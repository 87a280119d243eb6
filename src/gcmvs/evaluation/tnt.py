"""Tanks and Temples: precision, recall and F-score at τ (the official toolbox's metric) and the online
submission (one PLY and one camera log per scene).

Only the training scenes have public ground truth (Barn, Caterpillar, Church, Courthouse, Ignatius,
Meetingroom, Truck; τ in :data:`TAU`), in the toolbox's layout, one folder per scene::

    {scene}/{scene}.ply          ground-truth points
    {scene}/{scene}.json         crop volume (open3d's selection-polygon format)
    {scene}/{scene}_trans.txt    4x4 alignment, reference COLMAP frame -> GT frame

The intermediate and advanced scenes (:data:`TNT_SCENES`) are scored online from ``{scene}.ply`` and
``{scene}.log`` (:func:`package_submission`).

:func:`evaluate_tnt` follows the toolbox's ``EvaluateHisto``: transform the reconstruction into the GT frame,
crop both clouds with the scene's selection-polygon volume (``X.json``), voxel-downsample both at τ/2, take
nearest-neighbour distances both ways; precision = share of reconstruction points within τ of the GT, recall
= share of GT points within τ of the reconstruction, F = 2PR/(P+R). The toolbox first aligns the
reconstruction (camera-trajectory RANSAC, then three point-to-point ICP refinements with scaling inside the
crop); :func:`refine_alignment` is those three ICP steps from a given start (e.g. ``X_trans.txt`` for a
reconstruction in the reference COLMAP frame, as MVSNet-family outputs are); the trajectory RANSAC is not
done.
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

from gcmvs.data.errors import MVSFormatError
from gcmvs.data.io import atomic_write, read_cam, read_pair
from gcmvs.evaluation.dtu import read_points, require_file

__all__ = ["TAU", "TNT_SCENES", "evaluate_tnt", "evaluate_tnt_scenes", "find_clouds", "format_tnt_markdown",
           "package_submission", "ply_vertex_count", "read_crop", "read_transform", "refine_alignment",
           "scene_extrinsics", "select_scenes", "tnt_gt_files", "write_log", "write_tnt_scores"]

TAU = {"Barn": 0.01, "Caterpillar": 0.005, "Church": 0.025, "Courthouse": 0.025, "Ignatius": 0.003,
       "Meetingroom": 0.01, "Truck": 0.005}
#: The scenes of the online benchmark, by group.
TNT_SCENES = {"intermediate": ("Family", "Francis", "Horse", "Lighthouse", "M60", "Panther", "Playground",
                               "Train"),
              "advanced": ("Auditorium", "Ballroom", "Courtroom", "Museum", "Palace", "Temple")}
#: The toolbox's last ICP step thins both clouds uniformly to about this many points.
_MAX_ICP_POINTS = 4_000_000
_SCORE_KEYS = ("precision", "recall", "fscore")


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))


# --- ground truth
def tnt_gt_files(gt_root: str | os.PathLike, scene: str) -> tuple[Path, Path, Path]:
    """The GT points, crop volume and alignment of ``scene`` under ``gt_root`` (which need not exist)."""
    folder = Path(gt_root) / scene
    return folder / f"{scene}.ply", folder / f"{scene}.json", folder / f"{scene}_trans.txt"


def read_crop(path: str | os.PathLike) -> o3d.visualization.SelectionPolygonVolume:
    """The scene's crop volume (``X.json``, open3d's selection-polygon format), with a clear error."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such crop-volume file")
    volume = o3d.visualization.read_selection_polygon_volume(str(path))
    if len(volume.bounding_polygon) < 3:
        raise ValueError(f"{path}: not a selection-polygon volume (needs a bounding_polygon of >= 3 points, "
                         f"orthogonal_axis, axis_min, axis_max)")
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
        raise MVSFormatError.at(path, f"expected 4 rows of 4 finite numbers, got {[len(r) for r in rows]} "
                                      f"numbers per row")
    if not np.allclose(matrix[3], [0, 0, 0, 1]) or abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
        raise MVSFormatError.at(path, f"not an invertible similarity (last row {matrix[3].tolist()}, "
                                      f"expected 0 0 0 1)")
    return matrix


# --- scoring
def _prepare(points: np.ndarray, crop, voxel: float) -> o3d.geometry.PointCloud:
    cloud = _cloud(points)
    if crop is not None:
        cloud = crop.crop_point_cloud(cloud)
    return cloud.voxel_down_sample(voxel)


def evaluate_tnt(points: np.ndarray, gt_points: np.ndarray, tau: float, crop=None,
                 transform: np.ndarray | None = None) -> dict[str, float]:
    """Precision, recall and F-score (fractions in [0, 1]) of a reconstruction at threshold ``tau``.

    Args:
        points: ``[N, 3]`` reconstruction (non-finite points are dropped and counted).
        gt_points: ``[M, 3]`` ground truth.
        tau: distance threshold, scene units (metres for Tanks and Temples).
        crop: a :func:`read_crop` volume applied to both clouds, or None.
        transform: ``[4, 4]`` reconstruction -> GT frame, applied first (None: identity).

    Returns:
        ``precision``, ``recall``, ``fscore``, ``n_points`` and ``n_gt`` (after crop and τ/2 voxels),
        ``n_nan_dropped``.
    """
    points = np.asarray(points, dtype=np.float64)
    finite = np.isfinite(points).all(axis=1)
    points = points[finite]
    if transform is not None:
        points = points @ np.asarray(transform)[:3, :3].T + np.asarray(transform)[:3, 3]
    recon = _prepare(points, crop, tau / 2)
    gt = _prepare(gt_points, crop, tau / 2)
    if len(recon.points) == 0 or len(gt.points) == 0:
        raise ValueError(f"nothing to score inside the crop volume: {len(recon.points)} reconstruction and "
                         f"{len(gt.points)} ground-truth points")
    d_recon = np.asarray(recon.compute_point_cloud_distance(gt))
    d_gt = np.asarray(gt.compute_point_cloud_distance(recon))
    precision, recall = float((d_recon < tau).mean()), float((d_gt < tau).mean())
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"precision": precision, "recall": recall, "fscore": fscore, "n_points": len(recon.points),
            "n_gt": len(gt.points), "n_nan_dropped": int((~finite).sum())}


def _thin(cloud: o3d.geometry.PointCloud) -> o3d.geometry.PointCloud:
    """Every k-th point so that about :data:`_MAX_ICP_POINTS` remain (the toolbox's uniform step)."""
    every = round(len(cloud.points) / _MAX_ICP_POINTS)
    return cloud.uniform_down_sample(every) if every > 1 else cloud


def refine_alignment(points: np.ndarray, gt_points: np.ndarray, tau: float, crop,
                     init: np.ndarray) -> np.ndarray:
    """The toolbox's three ICP refinements (point-to-point with scaling, 20 iterations each, inside the crop):
    voxels τ with threshold 80τ, voxels τ/2 with 20τ, then the clouds thinned to ~4e6 points with 2τ.

    Returns:
        ``[4, 4]`` reconstruction -> GT frame.
    """
    reg = o3d.pipelines.registration
    estimation = reg.TransformationEstimationPointToPoint(with_scaling=True)
    criteria = reg.ICPConvergenceCriteria(max_iteration=20)
    points, target = np.asarray(points, dtype=np.float64), crop.crop_point_cloud(_cloud(gt_points))
    transform = np.asarray(init, dtype=np.float64)
    for voxel, threshold in ((tau, 80 * tau), (tau / 2, 20 * tau), (None, 2 * tau)):
        # each step starts where the last ended: move, crop, downsample, then ICP from the identity
        src = crop.crop_point_cloud(_cloud(points @ transform[:3, :3].T + transform[:3, 3]))
        if voxel is None:
            src, tgt = _thin(src), _thin(target)
        else:
            src, tgt = src.voxel_down_sample(voxel), target.voxel_down_sample(voxel)
        step = reg.registration_icp(src, tgt, threshold, np.eye(4), estimation, criteria).transformation
        transform = step @ transform
    return transform


def find_clouds(source: str | os.PathLike) -> dict[str, Path]:
    """``{scene: cloud}`` from a folder of ``{scene}.ply`` files or a glob of them (e.g.
    ``outputs/tnt/*/dynamic_fusion/*.ply``, what ``python -m gcmvs.fusion --dataset tnt`` writes).

    Raises:
        FileNotFoundError: neither a folder nor a glob; ValueError: two files name one scene.
    """
    source = os.fspath(source)
    if Path(source).is_dir():
        matches = sorted(Path(source).glob("*.ply"))
    elif glob.has_magic(source):
        matches = [Path(p) for p in sorted(glob.glob(source)) if Path(p).is_file()]
    else:
        raise FileNotFoundError(f"{source}: point-cloud folder not found (and it is not a glob pattern)")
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
        raise ValueError(f"{scene}: no threshold known (τ is given for the training scenes "
                         f"{', '.join(TAU)}); pass --tau")
    return TAU[scene]


def evaluate_tnt_scenes(clouds: Mapping[str, str | os.PathLike], gt_root: str | os.PathLike,
                        tau: float | None = None, refine: bool = False,
                        on_scene: Callable[[dict], None] | None = None) -> list[dict]:
    """Score several scenes; every input file is checked before the first (slow) evaluation.

    Args:
        clouds: ``{scene: reconstruction .ply}``, the reconstruction in the reference COLMAP frame.
        gt_root: the toolbox's training-data root (module docstring).
        tau: one threshold for every scene (None: :data:`TAU`).
        refine: refine ``X_trans.txt`` with :func:`refine_alignment` before scoring.
        on_scene: called with each row as soon as it is done (progress display).

    Returns:
        One row per scene, in the order of ``clouds``: ``{"scene", "tau", **evaluate_tnt(...)}``.
    """
    if not Path(gt_root).is_dir():
        raise FileNotFoundError(f"{gt_root}: Tanks and Temples ground-truth root not found (expected "
                                f"{{scene}}/{{scene}}.ply, .json and _trans.txt)")
    if not clouds:
        raise ValueError("no scenes to evaluate")
    taus = {scene: _scene_tau(scene, tau) for scene in clouds}
    for scene, path in clouds.items():
        require_file(Path(path), f"reconstruction of {scene}")
        for file, what in zip(tnt_gt_files(gt_root, scene), ("ground-truth points", "crop volume",
                                                             "alignment (COLMAP -> GT)"), strict=True):
            require_file(file, f"{what} of {scene}")
    rows = []
    for scene, path in clouds.items():
        gt_path, crop_path, trans_path = tnt_gt_files(gt_root, scene)
        gt, crop = read_points(gt_path, "ground truth"), read_crop(crop_path)
        transform = read_transform(trans_path)
        points = read_points(path, "reconstruction")
        if refine:
            transform = refine_alignment(points, gt, taus[scene], crop, transform)
        try:
            scores = evaluate_tnt(points, gt, taus[scene], crop, transform)
        except ValueError as err:
            raise MVSFormatError.at(path, f"{err} (is it in the frame of {trans_path.name}?)") from None
        rows.append({"scene": scene, "tau": taus[scene], **scores})
        if on_scene is not None:
            on_scene(rows[-1])
    return rows


def _table(rows: Sequence[Mapping], digits: int) -> list[list[str]]:
    """Header, one line per scene and the mean line (precision, recall, F in %; counts empty in the mean)."""
    header = ["scene", "tau", "precision_pct", "recall_pct", "fscore_pct", "n_points", "n_gt"]
    lines = [header]
    for r in rows:
        lines.append([r["scene"], f"{r['tau']:g}", *(f"{100 * r[k]:.{digits}f}" for k in _SCORE_KEYS),
                      str(r["n_points"]), str(r["n_gt"])])
    lines.append(["mean", "", *(f"{100 * np.mean([r[k] for r in rows]):.{digits}f}" for k in _SCORE_KEYS),
                  "", ""])
    return lines


def format_tnt_markdown(rows: Sequence[Mapping]) -> str:
    """The per-scene rows and the mean row as a markdown table (%, 2 decimals)."""
    header, *body = _table(rows, 2)
    lines = [header, ["---:"] * len(header), *body]
    return "".join(f"| {' | '.join(line)} |\n" for line in lines)


def write_tnt_scores(rows: Sequence[Mapping], out: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``tnt_scores.csv`` (%, 4 decimals) and ``tnt_scores.md`` into ``out``, atomically."""
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(_table(rows, 4))
    paths = Path(out) / "tnt_scores.csv", Path(out) / "tnt_scores.md"
    atomic_write(paths[0], buffer.getvalue().encode())
    atomic_write(paths[1], format_tnt_markdown(rows).encode())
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


_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8,
              "float64": 8}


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
            raise MVSFormatError.at(path, f"{actual} bytes, but its header declares {vertices} vertices "
                                          f"({expected} bytes): truncated or corrupt")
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
        raise MVSFormatError.at(folder / "pair.txt", f"view ids are not 0..{len(views) - 1} (e.g. "
                                                     f"{', '.join(map(str, gaps))} absent): the log needs "
                                                     f"one pose per image, in image order")
    cams = [folder / "cams" / f"{v:08d}_cam.txt" for v in views]
    for v, cam in zip(views, cams, strict=True):
        require_file(cam, f"camera of view {v} (the log needs a pose for every view of pair.txt)")
    return [read_cam(cam).extrinsic for cam in cams]


def _scene_folder(depth_root: Path, scene: str) -> Path | None:
    """Where ``gcmvs.test`` put the scene: ``{group}/{scene}`` (``scenes=tnt``) or ``{scene}``."""
    groups = [g for g, scenes in TNT_SCENES.items() if scene in scenes]
    candidates = [depth_root / g / scene for g in groups] + [depth_root / scene]
    return next((p for p in candidates if p.is_dir()), None)


def package_submission(clouds: Mapping[str, Path], depth_root: str | os.PathLike, out: str | os.PathLike,
                       scenes: Sequence[str], overwrite: bool = False,
                       on_scene: Callable[[dict], None] | None = None) -> list[dict]:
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
        raise FileNotFoundError(f"{len(set(no_cloud + no_folder))} of {len(scenes)} scene(s) missing for the "
                                f"submission: {'; '.join(why)}")
    plan = []
    for scene in scenes:
        ply, log = out / f"{scene}.ply", out / f"{scene}.log"
        extrinsics = scene_extrinsics(folders[scene])
        plan.append((scene, ply, log, ply_vertex_count(clouds[scene]), len(extrinsics),
                     _log_bytes(extrinsics, os.fspath(log))))
    same_ply = {scene: ply.is_file() and filecmp.cmp(clouds[scene], ply, shallow=False)
                for scene, ply, *_ in plan}
    same_log = {scene: log.is_file() and log.read_bytes() == text for scene, _, log, *_, text in plan}
    conflicts = [p.name for scene, ply, log, *_ in plan
                 for p, same in ((ply, same_ply[scene]), (log, same_log[scene])) if p.exists() and not same]
    if conflicts and not overwrite:
        raise FileExistsError(f"{out}: {', '.join(conflicts)} already exist with other content; pass "
                              f"--overwrite to replace them")
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for scene, ply, log, n_points, n_views, text in plan:
        if not same_ply[scene]:
            atomic_write(ply, clouds[scene].read_bytes())
        if not same_log[scene]:
            atomic_write(log, text)
        rows.append({"scene": scene, "n_points": n_points, "n_views": n_views,
                     "ply": "unchanged" if same_ply[scene] else "written",
                     "log": "unchanged" if same_log[scene] else "written"})
        if on_scene is not None:
            on_scene(rows[-1])
    return rows
