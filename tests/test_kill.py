"""Cluster life: ``gcmvs.test``, ``gcmvs.fusion``, ``gcmvs.evaluate`` and ``gcmvs.experiments`` SIGKILLed
mid-way (the whole process group, at the moment the command opens a chosen output for writing) leave no file
that a later step would take for complete, write every output through a temporary file, and finish
correctly when the same command is run again."""

from __future__ import annotations

import csv
import json
import math
import signal
from pathlib import Path

import pytest

from cli_inputs import is_temporary, perfect_recon, run_module, written
from gcmvs.data.io import read_cam, read_image, read_pair, read_pfm

pytestmark = pytest.mark.slow

KILLED = -signal.SIGKILL
VIEWS = 4
# gcmvs.test at a tiny size: 64 x 64 network input, 2 views, 8 planes per stage
TEST_ARGS = [
    "scenes.scenes=[scan1]",
    "scenes.num_views=2",
    "scenes.max_size=[64,96]",
    "cascade.ndepths=[8,8,8]",
    "num_workers=0",
    "device=cpu",
]
HYDRA_OWN = {"config.yaml", "hydra.yaml", "overrides.yaml", "multirun.yaml"}  # Hydra's records, not ours


@pytest.fixture(scope="module")
def scan(dtu_test_scan) -> Path:
    assert len(list((dtu_test_scan / "scan1" / "cams").glob("*_cam.txt"))) == VIEWS
    return dtu_test_scan


def _check_readable(path: Path) -> None:
    """Read ``path`` as the next step would; raises if it is not complete."""
    if path.suffix == ".pfm":
        read_pfm(path)
    elif path.name.endswith("_cam.txt"):
        read_cam(path)
    elif path.suffix in (".jpg", ".png"):
        read_image(path)
    elif path.name == "pair.txt":
        read_pair(path)
    elif path.suffix == ".ply":
        from gcmvs.evaluation.dtu import read_points

        read_points(path)
    elif path.suffix == ".json":
        json.loads(path.read_text())
    elif path.suffix == ".csv":
        assert len(list(csv.reader(path.open()))) >= 2, path


def _outputs(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file() and not is_temporary(p))


def _assert_atomic(log: Path, allowed=lambda p: False) -> None:
    direct = [p for p in written(log) if not is_temporary(p) and not allowed(p)]
    assert written(log) and not direct, f"written in place (a kill mid-write leaves half a file): {direct}"


def test_killed_inference_leaves_whole_views_and_resumes(scan, random_weights, tmp_path):
    out, log = tmp_path / "depth", tmp_path / "writes.txt"
    args = [f"scenes.root={scan}", f"ckpt_path={random_weights}", f"out_dir={out}", *TEST_ARGS]
    # killed while writing view 1: after its depth and confidence maps, at its depth preview
    proc = run_module(
        "gcmvs.test", args, tmp_path, kill_at=r"depth_est/\.00000001\.png\.", watch=out, log=log
    )
    assert proc.returncode == KILLED, proc.stderr[-2000:]
    folder = out / "scan1"
    assert (folder / "depth_est" / "00000001.pfm").is_file()
    assert not (folder / "cams" / "00000001_cam.txt").exists()  # the view's completion marker comes last
    complete = len(list((folder / "cams").glob("*_cam.txt")))  # the views inferred before view 1
    for path in _outputs(out):
        _check_readable(path)
    _assert_atomic(log)

    log.unlink()
    again = run_module("gcmvs.test", args, tmp_path, watch=out, log=log)
    assert again.returncode == 0, again.stderr[-3000:]
    assert 1 <= complete < VIEWS - 1
    expected = f"{VIEWS - complete} of {VIEWS} views to infer ({complete} already written)"
    assert expected in again.stdout + again.stderr
    for v in range(VIEWS):
        for name in (
            f"depth_est/{v:08d}.pfm",
            f"confidence/{v:08d}.pfm",
            f"cams/{v:08d}_cam.txt",
            f"images/{v:08d}.jpg",
        ):
            _check_readable(folder / name)
    assert read_pfm(folder / "depth_est" / "00000001.pfm").shape == (64, 64)  # 400x300 -> 64 x 85, floored
    _assert_atomic(log)


def test_killed_fusion_leaves_no_cloud_and_reruns(scan, tmp_path):
    fused, log = tmp_path / "fused", tmp_path / "writes.txt"
    args = [
        str(scan / "scan1"),
        "--method",
        "normal",
        "--out",
        str(fused / "mvsnet001_l3.ply"),
        "--device",
        "cpu",
        "--quiet",
        "--thres-view",
        "2",
        "--conf",
        "0.5",
    ]
    proc = run_module("gcmvs.fusion", args, tmp_path, kill_at=r"mvsnet001_l3\.ply", watch=fused, log=log)
    assert proc.returncode == KILLED, proc.stderr[-2000:]
    assert not fused.exists() or _outputs(fused) == []  # no cloud that the scorer would read
    _assert_atomic(log)

    again = run_module("gcmvs.fusion", args, tmp_path)
    assert again.returncode == 0, again.stderr[-2000:]
    from gcmvs.evaluation.dtu import read_points

    points = read_points(fused / "mvsnet001_l3.ply")
    assert f"{len(points)} points" in again.stdout and len(points) > 1000


def test_killed_scoring_leaves_whole_tables_and_reruns(scan, tmp_path):
    recon, scores, log = perfect_recon(scan, tmp_path / "recon"), tmp_path / "scores", tmp_path / "w.txt"
    args = ["dtu", "--recon", str(recon), "--gt", str(scan), "--out", str(scores)]
    # killed after the CSV, when it opens the markdown table
    proc = run_module("gcmvs.evaluate", args, tmp_path, kill_at=r"dtu_scores\.md", watch=scores, log=log)
    assert proc.returncode == KILLED, proc.stderr[-2000:]
    assert [p.name for p in _outputs(scores)] == ["dtu_scores.csv"]
    _check_readable(scores / "dtu_scores.csv")
    _assert_atomic(log)

    again = run_module("gcmvs.evaluate", args, tmp_path)
    assert again.returncode == 0, again.stderr[-2000:]
    rows = list(csv.DictReader((scores / "dtu_scores.csv").open()))
    assert [r["scan"] for r in rows] == ["1", "mean"] and math.isfinite(float(rows[0]["overall"]))
    assert (scores / "dtu_scores.md").read_text().count("\n") == 4  # header, rule, scan 1, mean


def test_killed_table_job_is_incomplete_then_finishes(scan, random_weights, tmp_path):
    runs, log = tmp_path / "table1", tmp_path / "writes.txt"
    tests = ",".join(f"'{a}'" for a in TEST_ARGS)
    args = [
        "run",
        "table1",
        "--dir",
        str(runs),
        f"protocol.scenes_root={scan}",
        f"protocol.gt_root={scan}",
        f"protocol.ckpt_path={random_weights}",
        f"protocol.test_overrides=[{tests}]",
        "protocol.fusion.method=normal",
        "++protocol.fusion.thres_view=0",
        "++protocol.fusion.conf=0.0",
    ]
    # killed in the job's scoring step: depth maps and cloud written, the score tables half done
    proc = run_module(
        "gcmvs.experiments", args, tmp_path, kill_at=r"/0/eval/\.dtu_scores\.md", watch=runs, log=log
    )
    assert proc.returncode == KILLED, proc.stdout[-2000:] + proc.stderr[-2000:]
    job = runs / "0"
    assert (job / "eval" / "fused" / "mvsnet001_l3.ply").is_file() and not (job / "eval.json").exists()
    for path in _outputs(job / "eval"):
        _check_readable(path)
    _assert_atomic(log, lambda p: p.name in HYDRA_OWN or p.suffix == ".log")
    collected = run_module("gcmvs.experiments", ["collect", "table1", str(runs)], tmp_path)
    assert collected.returncode == 0 and "**incomplete** — no eval.json" in collected.stdout

    again = run_module("gcmvs.experiments", args, tmp_path)  # the same command again
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert f"0 of {VIEWS} views to infer ({VIEWS} already written)" in again.stdout + again.stderr
    record = json.loads((job / "eval.json").read_text())
    assert record["status"] == "ok" and {"acc", "comp", "overall"} <= set(record["metrics"])
    statuses = {r["status"] for r in csv.DictReader((runs / "table1.csv").open())}
    assert statuses == {"ok", "paper"}  # our job, and the peers' rows the paper prints
