"""gcmvs.reconstruct: the one path from depth maps to fused clouds to DTU scores, and its policy for a scan
whose fusion keeps no point — scored NaN with its counts at 0, never dropped, never an error, so the means
are NaN too (and the score tables still list it)."""

from __future__ import annotations

import math

import pytest

from cli_inputs import dtu_scan
from gcmvs.evaluation import evaluate_dtu, load_dtu_gt, mean_scores, write_scores_csv
from gcmvs.evaluation.dtu import read_points
from gcmvs.reconstruct import reconstruct_dtu


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    return dtu_scan(tmp_path_factory.mktemp("dtu"), views=3)  # ray-cast depth maps, confidence 1


def test_rows_are_the_scores_of_the_written_clouds(scan, tmp_path):
    seen = {}
    rows = reconstruct_dtu(
        scan,
        [1],
        scan,
        tmp_path,
        {"method": "normal", "thres_view": 1},
        "cpu",
        on_cloud=lambda n, cloud: seen.setdefault(n, len(cloud.points)),
    )
    written = read_points(tmp_path / "mvsnet001_l3.ply")
    assert rows[0]["n_fused"] == seen[1] == len(written) > 0
    # the same float32 points from the file: the scorer's float64 arithmetic gives the same numbers exactly
    assert rows[0] == {"scan": 1, "n_fused": len(written), **evaluate_dtu(written, load_dtu_gt(scan, 1))}
    assert math.isfinite(rows[0]["overall"])


def test_a_scan_without_fused_points_scores_nan(scan, tmp_path, caplog):
    # every confidence is 1: a threshold above it keeps no pixel
    rows = reconstruct_dtu(scan, [1], scan, tmp_path, {"method": "normal", "conf": 1.5}, "cpu")
    assert rows[0]["scan"] == 1 and rows[0]["n_fused"] == 0 and rows[0]["n_points"] == 0
    assert all(math.isnan(rows[0][k]) for k in ("acc", "comp", "overall"))
    assert "scan1: fusion kept 0 points" in caplog.text
    assert b"element vertex 0\n" in (tmp_path / "mvsnet001_l3.ply").read_bytes()  # the empty cloud, written
    assert all(math.isnan(v) for v in mean_scores(rows).values())
    write_scores_csv(rows, tmp_path / "scores.csv")  # listed, not dropped
    assert (tmp_path / "scores.csv").read_text().splitlines()[1].startswith("1,nan,nan,nan,0,")


def test_missing_ground_truth_fails_before_fusing(scan, tmp_path):
    with pytest.raises(FileNotFoundError, match="stl004_total.ply: DTU evaluation ground truth not found"):
        reconstruct_dtu(scan, [1, 4], scan, tmp_path)
    assert not list(tmp_path.iterdir())
