"""Scoring in bounded memory whatever the cloud: the peak resident memory of a child process that scores a
reconstruction with a dense cluster (coincident points, what fusing a degenerate depth map gives) — DTU
through the real command line (the point-cloud callback scores with the same ``evaluate_dtu``), TnT through
its scorer — and a truncated cloud refused on the TnT path as on the DTU one."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcmvs.data.errors import MVSFormatError
from gcmvs.data.synthetic.evalgt import write_dtu_eval_gt
from gcmvs.evaluation.tnt import evaluate_tnt_scenes
from gcmvs.fusion import write_ply

REPO = Path(__file__).resolve().parents[1]
# runs argv[1:] and prints the peak resident memory of that one child (KiB on Linux, bytes on macOS)
_PEAK = (
    "import resource, subprocess, sys\n"
    "proc = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
    "sys.stderr.write(proc.stderr)\n"
    "print(proc.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
)


def _peak_mib(*argv: str) -> tuple[int, float, str]:
    """Exit status, peak resident MiB and stderr of ``python argv...`` run in a child process."""
    proc = subprocess.run(
        [sys.executable, "-c", _PEAK, sys.executable, *argv],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    status, peak = map(int, proc.stdout.split()[-2:])
    return status, peak / (1 << 20 if sys.platform == "darwin" else 1 << 10), proc.stderr


def _grid(spacing: float, half: float, z: float) -> np.ndarray:
    t = np.arange(-half, half + spacing / 2, spacing)
    a, b = (g.ravel() for g in np.meshgrid(t, t))
    return np.c_[a, b, np.full(a.size, z)]


def test_dtu_scoring_of_a_dense_cluster_stays_small(tmp_path):
    # 12,000 coincident points have 12,000² / 2 = 7.2e7 neighbour pairs within 0.2 mm: the pair index array
    # alone of the old reduction (one query_pairs per step) is 7.2e7 · 16 B = 1.15 GB, and it measured a
    # 3.1 GB peak on this input (0.17 GB now). The bound is 3x the current peak.
    stl = _grid(0.25, 20.0, 500.0)  # 0.25 mm apart: the reduction keeps every surface point
    write_dtu_eval_gt(tmp_path / "gt", 7, stl, np.array([0.0, 0.0, 1.0, -495.0]), res=2.0, margin=30.0)
    cluster = np.repeat([[0.0, 0.0, 503.0]], 12_000, axis=0)
    recon = np.r_[stl + [0.0, 0.0, 0.5], cluster]
    write_ply(tmp_path / "fused" / "mvsnet007_l3.ply", recon, np.zeros(recon.shape, np.uint8))
    status, peak, stderr = _peak_mib(
        "-m",
        "gcmvs.evaluate",
        "dtu",
        "--recon",
        str(tmp_path / "fused"),
        "--gt",
        str(tmp_path / "gt"),
        "--out",
        str(tmp_path / "out"),
    )
    assert status == 0, stderr
    assert peak < 500, f"peak {peak:.0f} MiB"
    row = (tmp_path / "out" / "dtu_scores.csv").read_text().splitlines()[1].split(",")
    assert int(row[4]) == len(stl) + 1  # n_points: the cluster is reduced to one point


def test_tnt_scoring_of_a_dense_cluster_stays_small():
    # voxel_down_sample merges the cluster into one voxel before the distance queries: the peak is that of an
    # ordinary cloud of as many points (360 MiB measured for both; 0.41 GiB for both at 1.2 M points)
    code = (
        "import numpy as np\n"
        "from gcmvs.evaluation.tnt import evaluate_tnt\n"
        "t = np.arange(0, 1.0, 0.002)\n"
        "a, b = (g.ravel() for g in np.meshgrid(t, t))\n"
        "gt = np.c_[a, b, 0.05 * np.sin(5 * a)]\n"
        "recon = np.r_[gt[::10], np.repeat([[0.5, 0.5, 0.0]], 1_000_000, axis=0)]\n"
        "print(evaluate_tnt(recon, gt, 0.01)['n_points'])\n"
    )
    status, peak, stderr = _peak_mib("-c", code)
    assert status == 0, stderr
    assert peak < 600, f"peak {peak:.0f} MiB"


def test_tnt_refuses_a_truncated_cloud(tmp_path):
    scene = tmp_path / "gt" / "Barn"
    gt = _grid(0.01, 0.5, 0.0)
    write_ply(scene / "Barn.ply", gt, np.zeros(gt.shape, np.uint8))
    (scene / "Barn.json").write_text(
        json.dumps(
            {
                "class_name": "SelectionPolygonVolume",
                "version_major": 1,
                "version_minor": 0,
                "orthogonal_axis": "Z",
                "axis_min": -1.0,
                "axis_max": 1.0,
                "bounding_polygon": [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]],
            }
        )
    )
    (scene / "Barn_trans.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    cloud = tmp_path / "fused" / "Barn.ply"
    write_ply(cloud, gt, np.zeros(gt.shape, np.uint8))
    assert evaluate_tnt_scenes({"Barn": cloud}, tmp_path / "gt")[0]["fscore"] == pytest.approx(1.0)
    cloud.write_bytes(cloud.read_bytes()[:-100])
    with pytest.raises(
        MVSFormatError,
        match=rf"{cloud}: reconstruction: .* declares {len(gt)} vertices .*"
        rf"truncated",
    ):
        evaluate_tnt_scenes({"Barn": cloud}, tmp_path / "gt")
