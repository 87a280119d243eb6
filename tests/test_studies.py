"""The studies' analysis against hand-made curves with known answers, the CSV reader, one tiny study run end
to end through ``python -m gcmvs.experiments.studies`` (two trainings of one step each), and the warm-start
study's machinery (histograms against a loop, the regime test, and a tiny run: shared start, same data order,
resume).

Float comparisons (error model): the analysis is float64 means and standard deviations of ≤ 10 values:
≲ 10 roundings of 2.2e-16 at O(1), within the abs 1e-15 … 1e-12 used."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from gcmvs.consistency import GCPenalty
from gcmvs.data.datamodules import SyntheticBlendedMVSDataModule
from gcmvs.experiments import studies
from gcmvs.experiments.studies import (
    ARMS,
    CONSISTENT,
    CURVES_HEADER,
    HIST_EDGES,
    StudyError,
    arm_overrides,
    curve_spread,
    error_histogram,
    log_minutes,
    reach_ratio,
    read_curves,
    regime_step,
    run_logs,
    spread,
    steps_to_reach,
    with_consistent,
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
    path.write_text(
        "epoch,step,train/loss,val/loss,val/epe_intervals\n"
        "0,4,1.5,,\n"
        "0,4,,2.0,7.0\n"
        "0,9,,1.8,6.0\n"
        "0,9,,1.7,5.5\n"
    )  # a resumed run logged step 9 again: the last row wins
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


def test_logs_kept_across_resumes_are_merged_oldest_first(tmp_path):
    folder = tmp_path / "run" / "csv"
    folder.mkdir(parents=True)
    with pytest.raises(StudyError, match=r"metrics\.csv: cannot read the training log"):
        run_logs(tmp_path / "run")
    for k, text in ((10, "0,29,9.0\n"), (2, "0,19,8.0\n"), (0, "0,4,7.0\n0,9,6.5\n")):
        (folder / f"metrics.before-resume-{k}.csv").write_text("epoch,step,val/loss\n" + text)
    assert [p.name for p in run_logs(tmp_path / "run")] == [
        f"metrics.before-resume-{k}.csv" for k in (0, 2, 10)
    ]  # numeric order, no metrics.csv yet
    (folder / "metrics.csv").write_text("epoch,step,val/loss\n0,29,5.0\n0,39,4.0\n")
    logs = run_logs(tmp_path / "run")
    assert logs[-1].name == "metrics.csv"
    # step 30 was logged before the last resume and again after it: the newer value wins
    assert read_curves(*logs) == {"val/loss": [(5, 7.0), (10, 6.5), (20, 8.0), (30, 5.0), (40, 4.0)]}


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


def test_error_histogram_matches_loop_reference():
    rng = np.random.default_rng(0)
    err = np.concatenate([10 ** rng.uniform(-3, 3, 500), [HIST_EDGES[0], HIST_EDGES[-1]]])
    # keep every value away from the bin edges (ratio 10^(1/6) apart) so that float rounding cannot move one
    near = np.min(np.abs(np.log(err[:, None]) - np.log(HIST_EDGES[None, 1:-1])), axis=1) < 1e-9
    err = err[~near]
    count = rng.integers(0, 5, err.size)
    h = error_histogram(err, count, max_penalty=2.0, num_views=4)

    nbins = len(HIST_EDGES) - 1
    expect = {"consistent": [0] * nbins, "inconsistent": [0] * nbins}
    xi_all = xi_bad = 0.0
    for e, c in zip(err.tolist(), count.tolist(), strict=True):
        k = 0
        while k < nbins - 1 and e >= HIST_EDGES[k + 1]:  # the end bins take what lies outside the edges
            k += 1
        expect["consistent" if c == 0 else "inconsistent"][k] += 1
        xi = 1.0 + c / 4
        xi_all += xi
        xi_bad += xi if c > 0 else 0.0
    assert h["consistent"]["counts"] == expect["consistent"]
    assert h["inconsistent"]["counts"] == expect["inconsistent"]
    good = err[count == 0]
    assert h["consistent"]["pixels"] == good.size and h["inconsistent"]["pixels"] == err.size - good.size
    # float64 sums of ~500 terms of size <= 1e3: relative error ~1e-13
    assert h["consistent"]["mean_err"] == pytest.approx(sum(good.tolist()) / good.size, rel=1e-12)
    assert h["consistent_pixel_pct"] == pytest.approx(100 * good.size / err.size, rel=1e-12)
    assert h["weight_share_inconsistent"] == pytest.approx(xi_bad / xi_all, rel=1e-12)
    empty = error_histogram(np.zeros(0), np.zeros(0, np.int64), 2.0, 4)
    assert empty["weight_share_inconsistent"] is None and empty["consistent"]["mean_err"] is None


def test_regime_step_needs_both_conditions():
    epe = [(10, 3.0), (20, 1.9), (30, 1.5), (40, 2.5)]
    bad = [(10, 40.0), (20, 60.0), (30, 50.0), (40, 10.0)]
    curves = with_consistent({"val/epe_intervals": epe, "val/stage3/inconsistent_pct": bad})
    assert curves[CONSISTENT] == [(10, 60.0), (20, 40.0), (30, 50.0), (40, 90.0)]
    assert regime_step(curves) == 30  # step 10: EPE too high; 20: too few consistent; 30: both (50 counts)
    assert regime_step(curves, epe=1.0) is None
    assert regime_step({"val/epe_intervals": [(10, 0.5)]}) is None  # consistency not logged: never


def test_log_minutes_first_to_last_timestamp(tmp_path):
    log = tmp_path / "train.log"
    log.write_text(
        "[2026-12-18 15:04:58,364][a][INFO] - start\nTraceback (most recent call last):\n"
        "[2026-12-18 16:06:28,864][b][INFO] - end\n"
    )
    assert log_minutes(log) == pytest.approx(61.5 + 0.5 / 60, abs=1e-9)  # 1 h 1 min 30.5 s
    log.write_text("[2026-12-18 15:04:58,364][a][INFO] - only one line\n")
    assert log_minutes(log) is None and log_minutes(tmp_path / "absent.log") is None


def test_arms_differ_only_in_the_gc_keys(tmp_path):
    gc, no_gc = (arm_overrides(arm, 3, 20, tmp_path / "w.ckpt") for arm in ("gc", "no_gc"))
    assert [o for o in no_gc if o not in gc] == ARMS["no_gc"] and [o for o in gc if o not in no_gc] == []
    assert f"init_ckpt={(tmp_path / 'w.ckpt').resolve()}" in gc and "data.seed=3" in gc


def _train_rows(run_dir):
    with open(run_dir / "csv" / "metrics.csv", newline="") as f:
        return {
            int(r["step"]): float(r["train/stage3/epe"]) for r in csv.DictReader(f) if r["train/stage3/epe"]
        }


@pytest.mark.slow
def test_tiny_warmstart_shared_start_same_data_and_resume(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "ws"
    args = ["warmstart", "--seeds", "3", "--steps", "2", "--pretrain-steps", "2", "--out", str(out)]
    assert studies.main(args) == 0
    runs = out / "runs"
    warm = out / "warmstart.ckpt"
    # the warm start is the pretrain run's last checkpoint, and both arms loaded exactly that file
    pre_ckpt = runs / "pretrain" / "checkpoints" / "step00000002.ckpt"
    assert warm.read_bytes() == pre_ckpt.read_bytes()
    for arm in ARMS:
        assert f"network weights from {warm.resolve()}" in (runs / f"{arm}_seed3" / "train.log").read_text()
    # same weights and the same first batch: the first step's stage-3 error (before any update) is identical
    # in both arms, bit for bit (deterministic CPU); the pretrain run (random weights) differs
    gc, no_gc = _train_rows(runs / "gc_seed3"), _train_rows(runs / "no_gc_seed3")
    assert gc[0] == no_gc[0] and gc[0] != _train_rows(runs / "pretrain")[0]

    summary = json.loads((out / "summary.json").read_text())
    assert summary["study"] == "warmstart" and summary["seeds"] == [3]
    assert (summary["steps"], summary["pretrain_steps"]) == (2, 2)
    assert set(summary["regime"]) == {
        "epe_max",
        "consistent_pct_min",
        "pretrain_first_step",
        "pretrain_final",
        "warm_start_in_regime",
    }
    assert set(summary["final"]) == set(ARMS)
    assert set(summary["minutes"]) == {"pretrain", "gc_seed3", "no_gc_seed3"}
    assert set(summary["final"]["gc"]) == {"val/epe_intervals", CONSISTENT}
    ratio = summary["pairs"]["gc vs no_gc"]
    assert set(ratio["per_seed"]) == {"3"} and ratio["ratio"]["total"] == 1
    for name in ("warm_start", *ARMS):
        h = summary["histograms"][name]
        pixels = h["consistent"]["pixels"] + h["inconsistent"]["pixels"]
        assert pixels > 0 and sum(h["consistent"]["counts"]) + sum(h["inconsistent"]["counts"]) == pixels
    with open(out / "curves.csv", newline="") as f:
        variants = {r["variant"] for r in csv.DictReader(f)}
    assert variants == {"pretrain", "gc", "no_gc"}
    assert (out / "warmstart.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # killed after its last checkpoint, before it recorded the end: the rerun resumes it (and nothing else)
    record = runs / "no_gc_seed3" / "metrics.json"
    state = json.loads(record.read_text())
    record.write_text(json.dumps({**state, "status": "running"}))
    before, mtime = (out / "summary.json").read_text(), warm.stat().st_mtime_ns
    capsys.readouterr()
    assert studies.main(args) == 0
    printed = capsys.readouterr().out
    assert printed.count("reusing") == 2 and f"training {runs / 'no_gc_seed3'}" in printed
    assert json.loads(record.read_text())["status"] == "finished" and warm.stat().st_mtime_ns == mtime
    assert json.loads((out / "summary.json").read_text())["final"] == json.loads(before)["final"]


def _gt_consistency(tmp_path, style):
    """Share (%) of valid stage-3 pixels whose GT depth is consistent in all M = 4 views, over 6 samples."""
    dm = SyntheticBlendedMVSDataModule(
        tmp_path / "cache",
        scenes=2,
        views=12,
        height=32,
        width=64,
        style=style,
        num_views_net=3,
        num_gc_views=4,
        num_depth=128,
        num_workers=0,
    )
    assert dm.root.name.endswith("_easy") == (style == "easy")  # another style, another cached dataset
    dm.prepare_data()
    dm.setup("fit")
    gc = GCPenalty(num_gc_views=4)
    good = total = 0
    for i, batch in enumerate(dm.train_dataloader()):
        if i == 6:
            break
        xi, _ = gc("stage3", batch["depth"]["stage3"], batch)
        mask = batch["mask"]["stage3"] > 0.5
        good += int(((xi == 1) & mask).sum())
        total += int(mask.sum())
    assert total > 0
    return 100 * good / total


def test_easy_scenes_are_where_gc_can_act(tmp_path):
    # With the ground truth itself as the estimate, the default scenes leave most stage-3 pixels
    # inconsistent (views outside the image, occlusions): no estimate can make ξp informative there; the easy
    # scenes keep most of them consistent. Measured: 61 % vs 10 %; the bounds are far from both.
    easy, default = _gt_consistency(tmp_path, "easy"), _gt_consistency(tmp_path, "default")
    assert easy >= 45.0 and default <= 30.0
    with pytest.raises(ValueError, match="data.style: unknown scene style 'hard'"):
        SyntheticBlendedMVSDataModule(tmp_path / "cache", style="hard")
