"""The studies' analysis against hand-made curves with known answers, the CSV reader, and one tiny study run
end to end through ``python -m gcmvs.experiments.studies`` (two trainings of one step each).

Float comparisons (error model): the analysis is float64 means and standard deviations of ≤ 10 values:
≲ 10 roundings of 2.2e-16 at O(1), within the abs 1e-15 … 1e-12 used."""

from __future__ import annotations

import csv
import json
import math

import pytest

from gcmvs.experiments import studies
from gcmvs.experiments.studies import (
    CURVES_HEADER,
    StudyError,
    curve_spread,
    reach_ratio,
    read_curves,
    spread,
    steps_to_reach,
)


def test_steps_to_reach_first_step_at_or_below_target():
    curve = [(10, 5.0), (20, 3.0), (30, 3.5), (40, 2.0)]
    assert steps_to_reach(curve, 3.0) == 20  # equal counts as reached
    assert steps_to_reach(curve, 2.5) == 40
    assert steps_to_reach(curve, 9.0) == 10
    assert steps_to_reach(curve, 1.9) is None
    assert steps_to_reach([(10, math.nan), (20, 1.0)], 2.0) == 20  # a NaN validation never counts


def test_reach_ratio_known_answer_and_never_reached():
    base = [(10, 5.0), (20, 4.0), (30, 3.0)]  # ends at 3.0 after 30 steps
    fast = [(10, 4.0), (20, 2.5), (30, 1.0)]
    result = reach_ratio(fast, base)
    assert result == {"target": 3.0, "base_steps": 30, "gc_steps": 20, "reached": True, "ratio": 20 / 30}
    slow = [(10, 6.0), (20, 5.0), (30, 3.01)]
    never = reach_ratio(slow, base)
    assert never["reached"] is False and never["ratio"] is None and never["gc_steps"] is None
    assert reach_ratio(base, base)["ratio"] == 1.0  # the baseline itself reaches its final value at its end
    with pytest.raises(ValueError, match="empty"):
        reach_ratio([], base)


def test_spread_matches_float64_reference_and_skips_missing():
    values = [0.5, None, 0.8, 0.2]
    kept = [0.5, 0.8, 0.2]
    mean = sum(kept) / 3
    std = math.sqrt(sum((v - mean) ** 2 for v in kept) / 2)
    result = spread(values)
    assert result["n"] == 3 and result["total"] == 4
    assert result["mean"] == pytest.approx(mean, abs=1e-15) and result["std"] == pytest.approx(std, abs=1e-15)
    assert (result["min"], result["max"]) == (0.2, 0.8)
    assert spread([0.7])["std"] == 0.0
    assert spread([None, None]) == {"n": 0, "total": 2, "mean": None, "std": None, "min": None, "max": None}


def test_curve_spread_over_common_steps():
    a = [(5, 1.0), (10, 2.0), (15, 4.0)]
    b = [(5, 3.0), (10, 2.0), (15, 1.0)]
    c = [(10, 5.0), (15, 1.0)]  # no step 5: only steps 10 and 15 are compared
    result = curve_spread([a, b, c])

    def sample_std(v):
        m = sum(v) / len(v)
        return math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1))

    stds = [sample_std([2.0, 2.0, 5.0]), sample_std([4.0, 1.0, 1.0])]
    assert result["steps"] == 2
    assert result["mean_std"] == pytest.approx(sum(stds) / 2, abs=1e-12)
    assert result["max_std"] == pytest.approx(max(stds), abs=1e-12)
    assert result["final_range"] == 3.0 and result["final"]["mean"] == pytest.approx(2.0)
    assert curve_spread([a, a])["mean_std"] == 0.0


def test_read_curves_steps_resumed_rows_and_bad_values(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text("epoch,step,train/loss,val/loss,val/epe_intervals\n"
                    "0,4,1.5,,\n"
                    "0,4,,2.0,7.0\n"
                    "0,9,,1.8,6.0\n"
                    "0,9,,1.7,5.5\n")  # a resumed run logged step 9 again: the last row wins
    curves = read_curves(path)
    assert curves == {"val/loss": [(5, 2.0), (10, 1.7)], "val/epe_intervals": [(5, 7.0), (10, 5.5)]}
    path.write_text("epoch,step,val/loss\n0,4,abc\n")
    with pytest.raises(StudyError, match=r"metrics\.csv, line 2: .*val/loss='abc'"):
        read_curves(path)
    path.write_text("epoch,step,train/loss\n0,4,1.0\n")
    with pytest.raises(StudyError, match="no validation metrics"):
        read_curves(path)
    with pytest.raises(StudyError, match="cannot read"):
        read_curves(tmp_path / "absent.csv")


@pytest.mark.slow
def test_tiny_study_end_to_end_and_reused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # the synthetic scenes are generated into ./cache
    out = tmp_path / "study"
    assert studies.main(["stability", "--seeds", "3", "--steps", "1", "--out", str(out)]) == 0
    with open(out / "curves.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == CURVES_HEADER
    got = {(r[1], r[2], r[3], r[4]) for r in rows[1:]}
    for variant in ("gn_ws", "bn"):
        for metric in ("val/loss", "val/epe_intervals"):
            assert (variant, "3", "1", metric) in got  # one validation after the single step
    assert {r[0] for r in rows[1:]} == {"stability"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [3] and summary["steps"] == 1
    assert summary["spread"]["bn"]["val/loss"]["final_range"] == 0.0  # one seed: no spread
    loss = {r[1]: float(r[5]) for r in rows[1:] if r[4] == "val/loss"}
    assert summary["final"]["gn_ws"]["mean"] == pytest.approx(loss["gn_ws"])
    assert (out / "stability.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    capsys.readouterr()

    assert studies.main(["stability", "--seeds", "3", "--steps", "1", "--out", str(out)]) == 0
    assert capsys.readouterr().out.count("reusing") == 2  # finished runs are not trained again
