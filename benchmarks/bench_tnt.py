"""Tanks and Temples scoring timing: ``python -m gcmvs.evaluate tnt`` (unrefined, and refined: the whole
``run.py`` chain) against the official toolbox's ``run.py`` and its ``EvaluateHisto`` on the same files.

Run ``python -m benchmarks.bench_tnt [--toolbox CHECKOUT] [--recon-points N] [--gt-points N] [--keep DIR]``.
``CHECKOUT`` is a checkout of isl-org/TanksAndTemples (its ``python_toolbox/evaluation`` is run as shipped);
without it only gcmvs is timed.

The case, written in the official layout (``Barn/Barn.ply``, ``Barn.json`` crop, ``Barn_trans.txt`` with a
scale, ``Barn_COLMAP_SfM.log``; τ = 0.01 m): a building (a 2 x 1.6 x 1.2 m box) on wavy ground, 6 x 6 m,
of which a pentagon of about 5 x 5 m and 1.5 m high is the crop volume. The GT is uniform samples of the
surfaces; the reconstruction is independent samples with 0.3τ noise, two holes, 4 % outliers and a few-mm
similarity misalignment, written in the COLMAP frame (``inv(_trans.txt)``) with the reference cameras as its
log (what an MVSNet-family method submits), so that the trajectory RANSAC reproduces ``_trans.txt`` and the
ICP steps then have a misalignment to remove.

Every run is a fresh process (the interpreter and open3d start-up counted on both sides), one after the
other: gcmvs unrefined (``--recon Barn.ply --gt Barn``), gcmvs refined (``--traj Barn.log --refine``: camera
RANSAC, three ICP steps, scoring), the toolbox's ``run.py --dataset-dir Barn --traj-path Barn.log
--ply-path Barn.ply`` and its ``EvaluateHisto`` with ``_trans.txt`` (the unrefined score). The toolbox's
scores are read from the ``Barn.prf_tau_plotstr.txt`` it writes (full precision), ours from
``tnt_scores.csv`` (4 decimals of %).

Shims for the toolbox (open3d API renames only, applied in its process before ``run.py`` runs):

- ``open3d.registration`` is ``open3d.pipelines.registration`` (moved in open3d 0.10);
- ``RANSACConvergenceCriteria()`` takes ``max_iteration`` / ``max_validation`` as attributes and
  ``registration_ransac_based_on_correspondence(..., ransac_n, criteria)`` gets it as ``criteria=``
  (open3d >= 0.12 put a ``checkers`` argument before it and replaced ``max_validation`` by ``confidence``);
- open3d's random generator is seeded (``o3d.utility.random.seed(0)``), as ours is;
- matplotlib draws with the Agg backend (no display).

Wall and CPU (user + system, all threads) seconds are printed; on a shared machine compare CPU. Measured on a
2-core machine shared with other jobs (load average 2-4), ``--recon-points 300000 --gt-points 300000``: every
score equal to the toolbox's to the 4 printed decimals (unrefined 64.3011 %, refined 75.9032 % F). CPU s,
gcmvs against the toolbox in the same run:

- unrefined: 5.7-6.0 against 10.0-10.5 (1.75x);
- refined, ICP with open3d's loop for the first two steps: 42.8 against 47.1 (1.1x);
- refined, every step in ``_icp`` (batched k-nearest queries in spatial order, searching again only where
  the kept candidates no longer settle the nearest): 20.6-24.4 against 47.5-51.4 (2.1-2.3x).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gcmvs.evaluation.tnt import write_log
from gcmvs.fusion import write_ply

SCENE, TAU = "Barn", 0.01
#: COLMAP -> GT: scale 2.5, 30° about (1, 2, 3), a shift (metres).
_TRANS_ANGLE, _TRANS_AXIS, _TRANS_SCALE, _TRANS_SHIFT = 30.0, (1.0, 2.0, 3.0), 2.5, (1.0, -2.0, 0.5)
#: The reconstruction's misalignment in the GT frame: 0.15° about (0.3, 1, 0.2), scale 1.002, a few mm.
_MIS_ANGLE, _MIS_AXIS, _MIS_SCALE, _MIS_SHIFT = 0.15, (0.3, 1.0, 0.2), 1.002, (0.003, -0.002, 0.004)
_CAMERAS = 120

_SHIM = """
import os, runpy, sys, types
import matplotlib
matplotlib.use("Agg")
import open3d as o3d
reg = o3d.pipelines.registration
shim = types.ModuleType("open3d.registration")
shim.__dict__.update({k: getattr(reg, k) for k in dir(reg) if not k.startswith("__")})
class RANSACConvergenceCriteria:
    max_iteration, max_validation = 1000, 1000
def ransac(source, target, corres, distance, estimation, ransac_n, criteria):
    return reg.registration_ransac_based_on_correspondence(
        source, target, corres, distance, estimation, ransac_n,
        criteria=reg.RANSACConvergenceCriteria(max_iteration=criteria.max_iteration))
shim.RANSACConvergenceCriteria = RANSACConvergenceCriteria
shim.registration_ransac_based_on_correspondence = ransac
o3d.registration = shim
o3d.utility.random.seed(0)
folder = sys.argv[1]
sys.path.insert(0, folder)
os.chdir(folder)
"""
_RUN = (
    _SHIM
    + """
sys.argv = ["run.py"] + sys.argv[2:]
runpy.run_path("run.py", run_name="__main__")
"""
)
_HISTO = (
    _SHIM
    + """
import numpy as np
from evaluation import EvaluateHisto
gt_dir, ply, out = sys.argv[2:5]
scene = os.path.basename(gt_dir)
vol = o3d.visualization.read_selection_polygon_volume(os.path.join(gt_dir, scene + ".json"))
trans = np.loadtxt(os.path.join(gt_dir, scene + "_trans.txt"))
os.makedirs(out, exist_ok=True)
EvaluateHisto(o3d.io.read_point_cloud(ply), o3d.io.read_point_cloud(os.path.join(gt_dir, scene + ".ply")),
              trans, vol, float(sys.argv[5]) / 2, float(sys.argv[5]), out, 5, scene)
"""
)


def similarity(angle_deg: float, axis, scale: float, shift) -> np.ndarray:
    """[4, 4] x -> scale R x + shift, R the rotation by ``angle_deg`` about ``axis`` (Rodrigues)."""
    a, k = np.deg2rad(angle_deg), np.asarray(axis, float) / np.linalg.norm(axis)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    transform = np.eye(4)
    transform[:3, :3] = scale * (np.eye(3) + np.sin(a) * cross + (1 - np.cos(a)) * cross @ cross)
    transform[:3, 3] = shift
    return transform


def apply_transform(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ transform[:3, :3].T + transform[:3, 3]


def _ground(xy: np.ndarray) -> np.ndarray:
    return 0.05 * np.sin(1.3 * xy[:, 0]) * np.cos(0.9 * xy[:, 1])


def sample_surface(rng: np.random.Generator, count: int) -> np.ndarray:
    """[count, 3] uniform samples (by area) of the wavy 6 x 6 m ground and the box's four walls and roof."""
    faces = [(36.0, "ground"), (2.4, "x-"), (2.4, "x+"), (1.92, "y-"), (1.92, "y+"), (3.2, "roof")]
    areas = np.array([a for a, _ in faces])
    which = rng.choice(len(faces), size=count, p=areas / areas.sum())
    u, v = rng.uniform(size=(2, count))
    out = np.empty((count, 3))
    for i, (_, face) in enumerate(faces):
        m, uu, vv = which == i, u[which == i], v[which == i]
        if face == "ground":
            xy = np.c_[6 * uu - 3, 6 * vv - 3]
            out[m] = np.c_[xy, _ground(xy)]
        elif face in ("x-", "x+"):
            out[m] = np.c_[np.full(m.sum(), -1.0 if face == "x-" else 1.0), 1.6 * uu - 0.8, 1.2 * vv]
        elif face in ("y-", "y+"):
            out[m] = np.c_[2 * uu - 1, np.full(m.sum(), -0.8 if face == "y-" else 0.8), 1.2 * vv]
        else:
            out[m] = np.c_[2 * uu - 1, 1.6 * vv - 0.8, np.full(m.sum(), 1.2)]
    return out


def _camera_poses(trans: np.ndarray) -> np.ndarray:
    """[C, 4, 4] camera-to-world poses in the COLMAP frame: a ring 4.5 m out, looking at the box."""
    angles = np.linspace(0, 2 * np.pi, _CAMERAS, endpoint=False)
    poses = np.tile(np.eye(4), (_CAMERAS, 1, 1))
    inverse = np.linalg.inv(trans)
    rotation = trans[:3, :3] / np.cbrt(np.linalg.det(trans[:3, :3]))
    for c, angle in enumerate(angles):
        centre = np.array([4.5 * np.cos(angle), 4.5 * np.sin(angle), 1.6 + 0.2 * np.sin(5 * angle)])
        forward = -centre / np.linalg.norm(centre)
        right = np.cross(forward, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        look = np.stack([right, np.cross(forward, right), forward], 1)  # camera axes x, y, z in the GT frame
        poses[c, :3, :3] = rotation.T @ look
        poses[c, :3, 3] = apply_transform(inverse, centre)
    return poses


def make_case(root: Path, recon_points: int, gt_points: int, seed: int = 0) -> tuple[Path, Path, Path]:
    """Write the case (module docstring) under ``root``; the GT scene folder, reconstruction and its log."""
    rng = np.random.default_rng(seed)
    trans = similarity(_TRANS_ANGLE, _TRANS_AXIS, _TRANS_SCALE, _TRANS_SHIFT)
    gt_dir, recon_dir = root / "gt" / SCENE, root / "recon"
    gt_dir.mkdir(parents=True)
    gt = sample_surface(rng, gt_points)
    write_ply(gt_dir / f"{SCENE}.ply", gt, np.zeros(gt.shape, np.uint8))
    polygon = [[-2.5, -2.4, 0], [2.4, -2.5, 0], [2.6, 0.5, 0], [0.2, 2.5, 0], [-2.5, 2.2, 0]]
    (gt_dir / f"{SCENE}.json").write_text(
        json.dumps(
            {
                "class_name": "SelectionPolygonVolume",
                "version_major": 1,
                "version_minor": 0,
                "orthogonal_axis": "Z",
                "axis_min": -0.3,
                "axis_max": 1.5,
                "bounding_polygon": polygon,
            }
        )
    )
    np.savetxt(gt_dir / f"{SCENE}_trans.txt", trans)
    poses = _camera_poses(trans)
    extrinsics = list(np.linalg.inv(poses))
    write_log(gt_dir / f"{SCENE}_COLMAP_SfM.log", extrinsics)
    surface = sample_surface(rng, int(recon_points * 0.96))
    holes = (np.hypot(surface[:, 0] - 1.6, surface[:, 1] + 1.2) < 0.5) | (
        (surface[:, 0] > 0.999) & (np.hypot(surface[:, 1] - 0.2, surface[:, 2] - 0.6) < 0.3)
    )
    surface = surface[~holes] + rng.normal(0, 0.3 * TAU, (int((~holes).sum()), 3))
    outliers = rng.uniform([-3, -3, -0.2], [3, 3, 2.0], (recon_points - len(surface), 3))
    misaligned = similarity(_MIS_ANGLE, _MIS_AXIS, _MIS_SCALE, _MIS_SHIFT)
    recon = apply_transform(misaligned, np.concatenate([surface, outliers]))
    recon = rng.permutation(apply_transform(np.linalg.inv(trans), recon))
    write_ply(recon_dir / f"{SCENE}.ply", recon, np.zeros(recon.shape, np.uint8))
    write_log(recon_dir / f"{SCENE}.log", extrinsics)
    return gt_dir, recon_dir / f"{SCENE}.ply", recon_dir / f"{SCENE}.log"


def _timed(command: list[str], log: Path) -> tuple[float, float]:
    """Wall and CPU seconds (user + system, all threads) of a child process."""
    start, before = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    with open(log, "w") as f:
        done = subprocess.run(
            command, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "MPLBACKEND": "Agg"}
        )
    if done.returncode:
        raise SystemExit(f"{' '.join(command[:4])} ... failed (exit {done.returncode}); see {log}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    return time.perf_counter() - start, cpu


def run_ours(
    gt_dir: Path, ply: Path, log: Path, out: Path, refine: bool
) -> tuple[tuple[float, float], list[float]]:
    command = [
        sys.executable,
        "-m",
        "gcmvs.evaluate",
        "tnt",
        "--recon",
        str(ply),
        "--gt",
        str(gt_dir),
        "--out",
        str(out),
    ] + (["--traj", str(log), "--refine"] if refine else [])
    times = _timed(command, out.with_suffix(".log"))
    row = list(csv.reader((out / "tnt_scores.csv").open()))[1]
    return times, [float(v) for v in row[2:5]]


def run_toolbox(
    checkout: Path, gt_dir: Path, ply: Path, log: Path, out: Path, refine: bool
) -> tuple[tuple[float, float], list[float]]:
    folder = str(checkout.resolve() / "python_toolbox" / "evaluation")
    if refine:
        args = [
            _RUN,
            folder,
            "--dataset-dir",
            str(gt_dir),
            "--traj-path",
            str(log),
            "--ply-path",
            str(ply),
            "--out-dir",
            str(out),
        ]
    else:
        args = [_HISTO, folder, str(gt_dir), str(ply), str(out), str(TAU)]
    times = _timed([sys.executable, "-c", *args], out.with_suffix(".log"))
    precision, recall, fscore = np.loadtxt(out / f"{SCENE}.prf_tau_plotstr.txt")[:3]
    return times, [100 * precision, 100 * recall, 100 * fscore]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--toolbox", type=Path, help="a TanksAndTemples checkout to time against")
    parser.add_argument("--recon-points", type=int, default=1_500_000)
    parser.add_argument("--gt-points", type=int, default=1_000_000)
    parser.add_argument("--keep", type=Path, help="write the case and outputs here (kept), not in a temp dir")
    args = parser.parse_args()
    if args.toolbox and not (args.toolbox / "python_toolbox" / "evaluation" / "run.py").is_file():
        raise SystemExit(
            f"{args.toolbox}: not a TanksAndTemples checkout (no python_toolbox/evaluation/run.py)"
        )
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        gt_dir, ply, log = make_case(root, args.recon_points, args.gt_points)
        print(
            f"{SCENE}: reconstruction {args.recon_points:,} points, GT {args.gt_points:,} points, τ = {TAU}"
        )
        runs = {
            "gcmvs.evaluate tnt": lambda: run_ours(gt_dir, ply, log, root / "ours_plain", False),
            "gcmvs.evaluate tnt --traj --refine": lambda: run_ours(
                gt_dir, ply, log, root / "ours_refined", True
            ),
        }
        if args.toolbox:
            runs["toolbox EvaluateHisto with _trans.txt"] = lambda: run_toolbox(
                args.toolbox, gt_dir, ply, log, root / "toolbox_plain", False
            )
            runs["toolbox run.py"] = lambda: run_toolbox(
                args.toolbox, gt_dir, ply, log, root / "toolbox_run", True
            )
        else:
            print("no --toolbox checkout given: timing gcmvs only")
        results = {}
        print("| run | precision % | recall % | F % | wall s | CPU s |\n|---|---|---|---|---|---|")
        for name, fn in runs.items():
            (wall, cpu), scores = results[name] = fn()
            cells = " | ".join(f"{s:.4f}" for s in scores)
            print(f"| {name} | {cells} | {wall:.1f} | {cpu:.1f} |", flush=True)
    if args.toolbox:
        for ours, ref in (
            ("gcmvs.evaluate tnt", "toolbox EvaluateHisto with _trans.txt"),
            ("gcmvs.evaluate tnt --traj --refine", "toolbox run.py"),
        ):
            diff = max(abs(a - b) for a, b in zip(results[ours][1], results[ref][1], strict=True))
            (wall, cpu), (ref_wall, ref_cpu) = results[ours][0], results[ref][0]
            print(
                f"{ours}: {ref_wall / wall:.2f}x (wall), {ref_cpu / cpu:.2f}x (CPU) faster than {ref}; "
                f"scores differ by at most {diff:.4f} % points"
            )


if __name__ == "__main__":
    main()
