"""The paper tables: ``experiments/paper_tables.yaml`` complete and consistent with the sweeps, one table's
tiny variant end to end through ``python -m gcmvs.experiments run``, and ``collect`` on half-finished and
failed sweeps (every row written, the jobs that are not ok listed)."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gcmvs.experiments import CSV_HEADER, TableError, load_tables, sweep_overrides, write_outputs
from gcmvs.experiments.tables import PAPER_TABLES

TABLES = {"table1", "table2", "tnt", "table3", "table4", "table5", "table6", "dir"}


def _cli(args: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run([sys.executable, "-m", "gcmvs.experiments", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_paper_tables_are_complete_and_match_the_sweeps():
    tables = load_tables()
    assert set(tables) == TABLES
    for name, table in tables.items():
        # row i is job i of the sweep: same overrides, same order, same number
        assert [r.override for r in table.rows] == sweep_overrides(table.sweep), name
        for metric in table.metrics.values():
            assert metric.unit and metric.better in ("lower", "higher"), (name, metric)
        for row in table.rows:
            assert set(row.paper) == set(table.metrics), (name, row.name)
    assert [len(tables[t].rows) for t in ("table3", "table4", "table5", "table6")] == [2, 7, 7, 8]
    # the paper's setting appears with one value in every table that has it
    best = tables["table1"].rows[0].paper["overall"]
    assert best == 0.295
    assert tables["table3"].rows[0].paper["overall"] == best
    assert tables["table4"].rows[4].override == ("gc.num_gc_views=8",)
    assert tables["table4"].rows[4].paper["overall"] == best
    assert tables["table5"].rows[4].paper["overall"] == best
    assert tables["table6"].rows[-1].paper == {"overall": best, "epoch": 9.0}
    tnt = tables["tnt"].rows[0].paper
    inter = ["Family", "Francis", "Horse", "Lighthouse", "M60", "Panther", "Playground", "Train"]
    adv = ["Auditorium", "Ballroom", "Courtroom", "Museum", "Palace", "Temple"]
    # the printed intermediate mean (62.74) is 0.04 below the mean of the eight printed scores (62.78)
    assert sum(tnt[s] for s in inter) / 8 == pytest.approx(tnt["intermediate_mean"], abs=0.05)
    assert sum(tnt[s] for s in adv) / 6 == pytest.approx(tnt["advanced_mean"], abs=0.01)
    assert all(v is None for r in tables["dir"].rows for v in r.paper.values())
    assert tables["dir"].notes and "not available" in tables["dir"].notes[0]


def test_a_bad_table_file_names_the_file_and_the_key(tmp_path):
    data = yaml.safe_load(PAPER_TABLES.read_text())
    data["tables"]["table4"]["metrics"]["acc"]["better"] = "smaller"
    bad = tmp_path / "tables.yaml"
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(TableError, match=r"tables\.yaml: tables\.table4\.metrics\.acc\.better"):
        load_tables(bad)
    del data["tables"]["table4"]["metrics"]["acc"]
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(TableError, match=r"table4\.rows\[0\]\.paper: keys"):
        load_tables(bad)


def _fake_job(folder: Path, overrides: list[str], record: dict | None) -> None:
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    if record is not None:
        (folder / "eval.json").write_text(json.dumps(record))


def test_collect_lists_missing_incomplete_and_failed_jobs(tmp_path):
    """table4: jobs 0-2 ok, job 3 without its record, job 4 failed, jobs 5-6 never started."""
    table = load_tables()["table4"]
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "multirun.yaml").write_text("{}\n")
    for i, row in enumerate(table.rows[:5]):
        record = {"status": "ok", "metrics": {"acc": 1.0 + i, "comp": 2.0, "overall": 1.5 + i / 2,
                                              "epoch": 1}, "synthetic": False}
        if i == 4:
            record = {"status": "failed", "error": "ValueError: no point passed the fusion checks"}
        _fake_job(sweep / str(i), [*row.override, "+evaluation=dtu"], None if i == 3 else record)
    (sweep / "3" / "metrics.json").write_text(json.dumps({"status": "running"}))

    csv_path, md_path, markdown = write_outputs(table, sweep, tmp_path / "out")
    rows = _rows(csv_path)
    assert list(rows[0]) == list(CSV_HEADER)
    assert len(rows) == len(table.rows) * len(table.metrics)  # nothing dropped
    status = {int(r["job"]): r["status"] for r in rows}
    assert status == {0: "ok", 1: "ok", 2: "ok", 3: "incomplete", 4: "failed", 5: "missing", 6: "missing"}
    acc = {int(r["job"]): r for r in rows if r["metric"] == "acc"}
    assert float(acc[2]["value"]) == 3.0 and float(acc[2]["paper"]) == 0.326
    assert acc[5]["value"] == "" and float(acc[5]["paper"]) == 0.328
    assert {r["synthetic"] for r in rows} == {"false"} and {r["better"] for r in rows} == {"lower"}
    assert "3 of 7 jobs ok" in markdown and "Synthetic" not in markdown
    assert "job 3 (M = 7): **incomplete** — no eval.json (training running)" in markdown
    assert "job 4 (M = 8): **failed** — ValueError: no point passed the fusion checks" in markdown
    assert "job 6 (M = 10): **missing**" in markdown
    assert md_path.read_text() == markdown


def test_collect_refuses_a_sweep_of_another_table(tmp_path):
    table3 = load_tables()["table3"]
    sweep = tmp_path / "sweep"
    _fake_job(sweep / "0", ["gc.num_gc_views=4"], {"status": "ok", "metrics": {}})
    with pytest.raises(TableError, match="lack gc.max_penalty=2"):
        write_outputs(table3, sweep, tmp_path)
    proc = _cli(["collect", "table3", str(tmp_path / "nowhere")], tmp_path)
    assert proc.returncode == 1 and "no such multirun folder" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_tiny_table_runs_end_to_end_and_collects(tmp_path, synthetic_cache):
    run_dir, out = tmp_path / "table1", tmp_path / "tables"
    proc = _cli(["run", "table1", "--tiny", "--dir", str(run_dir), "--out", str(out),
                 f"paths.cache_dir={synthetic_cache}"], tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    record = json.loads((run_dir / "0" / "eval.json").read_text())
    assert record["status"] == "ok" and record["synthetic"] is True
    assert (run_dir / "0" / "metrics.json").is_file()
    assert (run_dir / "0" / "checkpoints" / "best.ckpt").is_file()
    assert list((run_dir / "0" / "eval" / "fused").glob("mvsnet001_l3.ply"))
    rows = _rows(out / "table1.csv")
    assert list(rows[0]) == list(CSV_HEADER)
    assert [(r["row"], r["metric"], r["status"]) for r in rows] == [
        ("GC-MVSNet", m, "ok") for m in ("acc", "comp", "overall")]
    for r in rows:
        assert float(r["value"]) == pytest.approx(record["metrics"][r["metric"]], rel=1e-5)
        assert r["synthetic"] == "true" and r["unit"] == "mm"
    overall = {r["metric"]: float(r["value"]) for r in rows}
    assert overall["overall"] == pytest.approx((overall["acc"] + overall["comp"]) / 2, rel=1e-5)
    assert "Synthetic numbers" in (out / "table1.md").read_text()

    # half finished: the job lost its record -> incomplete, listed; the CLI still writes the table
    (run_dir / "0" / "eval.json").unlink()
    proc = _cli(["collect", "table1", str(run_dir), "--out", str(out)], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert [r["status"] for r in _rows(out / "table1.csv")] == ["incomplete"] * 3
    assert "job 0 (GC-MVSNet): **incomplete** — no eval.json (training finished)" in proc.stdout
    shutil.rmtree(run_dir / "0")
    proc = _cli(["collect", "table1", str(run_dir), "--out", str(out)], tmp_path)
    assert [r["status"] for r in _rows(out / "table1.csv")] == ["missing"] * 3
