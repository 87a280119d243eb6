"""The paper tables: ``experiments/paper_tables.yaml`` complete and consistent with the sweeps, one table's
tiny variant end to end through ``python -m gcmvs.experiments run``, and ``collect`` on half-finished and
failed sweeps (every row written, the jobs that are not ok listed)."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gcmvs.experiments import CSV_HEADER, TableError, load_tables, sweep_overrides, write_outputs
from gcmvs.experiments.tables import PAPER_TABLES

REPO = Path(__file__).resolve().parents[1]
TABLES = {"table1", "table2", "tnt", "table3", "table4", "table5", "table6", "dir"}


def _cli(args: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run(
        [sys.executable, "-m", "gcmvs.experiments", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_paper_tables_are_complete_and_match_the_sweeps():
    tables = load_tables()
    assert set(tables) == TABLES
    for name, table in tables.items():
        # job row i is job i of the sweep: same overrides, same order, same number
        assert [r.override for r in table.jobs] == sweep_overrides(table.sweep), name
        for metric in table.metrics.values():
            assert metric.unit and metric.better in ("lower", "higher"), (name, metric)
        for row in table.rows:
            assert set(row.paper) == set(table.metrics), (name, row.name)
            assert row.paper_only == (row not in table.jobs) and (row.override == ()) >= row.paper_only
    assert [len(tables[t].jobs) for t in ("table3", "table4", "table5", "table6", "dir")] == [2, 7, 7, 10, 4]
    assert [len(tables[t].rows) for t in ("table1", "table2", "tnt")] == [20, 7, 13]
    # the paper's setting appears with one value in every table that has it
    gc_mvsnet = {"acc": 0.330, "comp": 0.260, "overall": 0.295}
    assert tables["table1"].jobs[0].paper == gc_mvsnet
    assert tables["table3"].jobs[1].override == ("gc.max_penalty=2",)
    assert tables["table3"].jobs[1].paper == gc_mvsnet
    assert tables["table4"].jobs[4].override == ("gc.num_gc_views=8",)
    assert tables["table4"].jobs[4].paper == {**gc_mvsnet, "epoch": 9.0}
    assert tables["table5"].jobs[4].paper["overall"] == gc_mvsnet["overall"]
    assert tables["table6"].jobs[-1].paper == {"overall": gc_mvsnet["overall"], "epoch": 9.0}
    assert tables["table2"].jobs[0].paper == {"epe": 0.48, "e1": 7.48, "e3": 2.78}
    tnt = tables["tnt"].jobs[0].paper
    inter = ["Family", "Francis", "Horse", "Lighthouse", "M60", "Panther", "Playground", "Train"]
    adv = ["Auditorium", "Ballroom", "Courtroom", "Museum", "Palace", "Temple"]
    # the printed intermediate mean (62.74) is 0.04 below the mean of the eight printed scores (62.78)
    assert sum(tnt[s] for s in inter) / 8 == pytest.approx(tnt["intermediate_mean"], abs=0.05)
    assert sum(tnt[s] for s in adv) / 6 == pytest.approx(tnt["advanced_mean"], abs=0.01)
    # the DIR table tests a ξp in [1, 3] checkpoint, and says so
    assert tables["dir"].checkpoint == ("gc.max_penalty=3",)
    assert "gc.max_penalty=3" in tables["dir"].notes[0] and "[1, 3]" in tables["dir"].title
    # every DTU training table trains 2 epochs in its tiny variant, so the epoch selection has a choice
    for name in ("table1", "table3", "table4", "table5", "table6"):
        assert tables[name].tiny_overrides == ("trainer.max_epochs=2",), name


# --- the paper's LaTeX tables, parsed here, against every number of paper_tables.yaml

PAPER_DIR = Path(__file__).resolve().parents[2] / "shared" / "paper"
_UNWRAP = re.compile(
    r"\\(?:textbf|underline|textcolor\{\w+\}|multirow\{\d+\}\{\*\}|parbox\[t\]\{\w+\}|"
    r"rotatebox\[origin=c\]\{90\}|multicolumn\{\d+\}\{\w\})\{([^{}]*)\}"
)
_NUMBER = re.compile(r"-?\d+(?:\.\d+)?")


def _clean(cell: str) -> str:
    """A LaTeX table cell as text: citations dropped, formatting macros unwrapped, math signs removed."""
    cell = re.sub(r"\\cite\{[^}]*\}", "", cell)
    while _UNWRAP.search(cell):
        cell = _UNWRAP.sub(r"\1", cell)
    return cell.replace("$", "").strip()


def _value(cell: str) -> float | None:
    """A printed number, None for a dash (not reported)."""
    if cell == "-":
        return None
    assert _NUMBER.fullmatch(cell), cell
    return float(cell)


def _latex_tables(text: str) -> dict[str, list[list[str]]]:
    """``{label: data rows}`` of every tabular of the paper: the rows with a number in them, cells cleaned."""
    tables = {}
    for match in re.finditer(r"\\begin\{tabular\}\{[^}]*\}(.*?)\\end\{tabular\}", text, re.S):
        label = re.search(r"\\label\{([^}]*)\}", text[match.end() :]).group(1)
        rows = []
        for line in match.group(1).split("\\\\"):
            line = re.sub(r"\\(?:toprule|midrule|bottomrule)|\\cmidrule\{[^}]*\}", "", line)
            cells = [_clean(c) for c in line.split("&")]
            if any(_NUMBER.fullmatch(c) for c in cells):
                rows.append(cells)
        tables[label] = rows
    return tables


def _flags(pipeline: str) -> tuple[bool, bool]:
    """(Other, GC) of a conf/pipeline/ row: GC-MVSNet's feature network + normalisation, the GC penalty."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"+pipeline={pipeline}"])
    return (cfg.model.feature, cfg.model.norm) == ("deformable", "gn_ws"), cfg.gc.enabled


def test_paper_tables_equal_the_papers_latex():
    """Every number of experiments/paper_tables.yaml is the one printed in the paper's LaTeX source, row by
    row in the paper's order (both are decimal literals: compared exactly); and the settings a row's name or
    override carries (M, thresholds, DIR, Other / GC) are the printed ones."""
    paper = PAPER_DIR / "000_95dc33578fd96d99.txt"
    if not paper.is_file():
        pytest.skip(f"the paper's LaTeX source is not here ({paper}): nothing to compare the tables with")
    latex = _latex_tables(paper.read_text())
    tables = load_tables()
    where = {
        "table1": "Table:DTU-model-comparison",
        "table2": "table:quantitative-comparison-on-blended",
        "tnt": "table:quantitative-comparison-tanks-and-temples",
        "table3": "table:range-of-per-pixel-penalty",
        "table4": "table:src views gc check ablation",
        "table5": "table:gc-module-hyperparameter",
        "table6": "table:performance-comparison-with-GC-module",
        "dir": "table:dir",
    }
    assert set(where) == set(tables)
    for name, table in tables.items():
        rows = latex[where[name]]
        assert len(rows) == len(table.rows), name
        metrics = list(table.metrics)
        for row, cells in zip(table.rows, rows, strict=True):
            if name == "tnt":
                printed = dict(zip(metrics, map(_value, cells[1:17]), strict=True))
            elif name == "table5":
                printed = {"acc": None, "comp": None, "overall": _value(cells[6])}
            elif name == "table4":
                printed = dict(zip(metrics, map(_value, cells[1:5]), strict=True))
            else:
                printed = dict(zip(metrics, map(_value, cells[-len(metrics) :]), strict=True))
            assert row.paper == printed, (name, row.name, cells)
            if name in ("table1", "table2", "tnt"):  # the method's name
                method = re.match(r"[A-Za-z][\w-]*", cells[1] if name == "table1" else cells[0]).group()
                assert row.name.startswith(method), (name, row.name, cells)
            elif name == "table3":
                assert row.override == (f"gc.max_penalty={cells[0].strip('[]').split(',')[1]}",)
            elif name == "table4":
                assert row.override == (f"gc.num_gc_views={cells[0]}",)
            elif name == "table5":
                depth, pixel = [float(c) for c in cells[0:3]], [float(c) for c in cells[3:6]]
                gc = yaml.safe_load(row.override[0].removeprefix("gc=").replace(":", ": ").replace(",", ", "))
                assert (gc["depth_thresh"], gc["pixel_thresh"]) == (depth, pixel), row.name
            elif name == "table6":
                ticks = tuple(c == "\\checkmark" for c in cells[-4:-2])
                assert ticks == _flags(row.override[0].removeprefix("+pipeline=")), row.name
            elif name == "dir":
                assert cells[0] == "[1,3]" and table.checkpoint == ("gc.max_penalty=3",)
                ratios = [float(c) for c in cells[1].split(",")]
                assert row.override == (f"protocol.depth_interval_ratios={ratios}".replace(" ", ""),)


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
        record = {
            "status": "ok",
            "metrics": {"acc": 1.0 + i, "comp": 2.0, "overall": 1.5 + i / 2, "epoch": 1},
            "synthetic": False,
        }
        if i == 4:
            record = {"status": "failed", "error": "ValueError: no point passed the fusion checks"}
        _fake_job(sweep / str(i), [*row.override, "+protocol=dtu"], None if i == 3 else record)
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
    with pytest.raises(TableError, match="lack gc.max_penalty=3"):
        write_outputs(table3, sweep, tmp_path)
    proc = _cli(["collect", "table3", str(tmp_path / "nowhere")], tmp_path)
    assert proc.returncode == 1 and "no such multirun folder" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_every_epoch_is_scored_once_and_the_best_is_reported(tmp_path):
    """score_epochs: one record per epoch checkpoint, kept on disk, so that a killed job re-scores only the
    epochs it had not scored; a failed epoch (nothing fused) is recorded and never chosen; best_epoch takes
    the lowest overall, the earlier of equal ones."""
    from gcmvs.experiments.job import best_epoch, epoch_checkpoints, score_epochs

    ckpts = tmp_path / "checkpoints"
    ckpts.mkdir()
    for name in ("epoch000", "epoch001", "epoch002", "epoch003", "best", "last", "step00000012"):
        (ckpts / f"{name}.ckpt").write_bytes(b"")
    paths = epoch_checkpoints(ckpts)
    assert [p.name for p in paths] == [f"epoch00{e}.ckpt" for e in range(4)]
    overall = {1: 0.3, 2: 0.3, 3: 0.4}  # epoch 0 fuses no point; epochs 1 and 2 tie
    calls, killed = [], {2}

    def score(ckpt: Path, work: Path) -> dict:
        epoch = int(ckpt.stem.removeprefix("epoch"))
        calls.append(epoch)
        if epoch in killed:
            raise KeyboardInterrupt  # the job is killed while scoring this epoch
        if epoch == 0:
            raise ValueError("scan1: no point passed the fusion checks")
        return {"metrics": {"acc": 2 * overall[epoch], "comp": 0.0, "overall": overall[epoch]}, "scenes": []}

    folder = tmp_path / "eval" / "epochs"
    with pytest.raises(KeyboardInterrupt):
        score_epochs(paths, folder, score)
    assert calls == [0, 1, 2] and sorted(p.name for p in folder.glob("*.json")) == [
        "epoch000.json",
        "epoch001.json",
    ]
    calls.clear()
    killed.clear()
    records = score_epochs(paths, folder, score)
    assert calls == [2, 3]  # the scored epochs, the failed one included, are read back
    assert [(r["epoch"], r["status"]) for r in records] == [(1, "failed"), (2, "ok"), (3, "ok"), (4, "ok")]
    assert "no point passed" in records[0]["error"]
    best = best_epoch(records)
    assert (best["epoch"], best["metrics"]["overall"], best["checkpoint"]) == (2, 0.3, str(paths[1]))
    assert score_epochs(paths, folder, score) == records and calls == [2, 3]  # nothing left to score
    with pytest.raises(ValueError, match="no epoch could be scored"):
        best_epoch(records[:1])
    (ckpts / "epoch001.ckpt").unlink()
    with pytest.raises(FileNotFoundError, match=r"epoch001\.ckpt: missing"):
        epoch_checkpoints(ckpts)


def test_collect_prints_the_peers_rows_as_the_papers(tmp_path):
    """table2: the peers' rows in the paper's order with status paper and no value of ours; the job row with
    ours; the fusion and epoch selection of the jobs named under the table."""
    table = load_tables()["table2"]
    sweep = tmp_path / "sweep"
    _fake_job(
        sweep / "0",
        ["+protocol=blendedmvs"],
        {"status": "ok", "metrics": {"epe": 0.5, "e1": 8.0, "e3": 3.0}, "synthetic": False, "fusion": None},
    )
    csv_path, _, markdown = write_outputs(table, sweep, tmp_path / "out")
    rows = _rows(csv_path)
    assert [(r["row"], r["job"], r["status"]) for r in rows if r["metric"] == "e1"] == [
        *(
            (name, "", "paper")
            for name in ("MVSNet", "CasMVSNet", "CVP-MVSNet", "Vis-MVSNet", "EPP-MVSNet", "TransMVSNet")
        ),
        ("GC-MVSNet", "0", "ok"),
    ]
    assert {r["value"] for r in rows if r["status"] == "paper"} == {""}
    assert "| MVSNet | – | paper | – | 1.49 | – | 21.98 | – | 8.32 |" in markdown
    assert "| GC-MVSNet | 0 | ok | 0.5 | 0.48 | 8 | 7.48 | 3 | 2.78 |" in markdown
    assert "1 of 1 jobs ok" in markdown and "Fusion" not in markdown

    table6 = load_tables()["table6"]
    for i, row in enumerate(table6.jobs):
        _fake_job(
            tmp_path / "t6" / str(i),
            list(row.override),
            {
                "status": "ok",
                "metrics": {"overall": 0.3, "epoch": 2},
                "synthetic": False,
                "fusion": {"method": "normal"},
                "epoch_selection": "test",
            },
        )
    markdown = write_outputs(table6, tmp_path / "t6", tmp_path / "out")[2]
    assert 'Fusion (from the jobs\' eval.json): `{"method": "normal"}`.' in markdown
    assert "Epoch selection `test`" in markdown and "chosen on the test set" in markdown


@pytest.mark.slow
def test_tiny_table_runs_end_to_end_and_collects(tmp_path, synthetic_cache):
    run_dir, out = tmp_path / "table1", tmp_path / "tables"
    # the machinery of a table: plain features (the deformable convolutions are most of a CPU step)
    light = [f"paths.cache_dir={synthetic_cache}", "model.feature=plain"]
    proc = _cli(["run", "table1", "--tiny", "--dir", str(run_dir), "--out", str(out), *light], tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    record = json.loads((run_dir / "0" / "eval.json").read_text())
    assert record["status"] == "ok" and record["synthetic"] is True
    assert (run_dir / "0" / "metrics.json").is_file()
    # both epochs of the tiny training scored through the point-cloud pipeline; the best one reported
    epochs = record["epochs"]
    assert [e["epoch"] for e in epochs] == [1, 2] and record["epoch_selection"] == "test"
    best = min(epochs, key=lambda e: (e["overall"], e["epoch"]))
    assert record["metrics"] == {k: best[k] for k in ("acc", "comp", "overall", "epoch")}
    assert record["checkpoint"] == str(
        run_dir.resolve() / "0" / "checkpoints" / f"epoch{best['epoch'] - 1:03d}.ckpt"
    )
    for e in epochs:
        work = run_dir / "0" / "eval" / "epochs" / f"epoch{e['epoch'] - 1:03d}"
        scored = json.loads(work.with_suffix(".json").read_text())
        assert scored["status"] == "ok" and scored["metrics"]["overall"] == e["overall"]
        fused = work / "fused" / "mvsnet001_l3.ply"
        assert fused.is_file() == (e is best)  # the other epochs' clouds are removed
    assert record["fusion"] == {"method": "normal", "thres_view": 1, "conf": 0.0}  # conf/protocol/dtu_tiny
    rows = _rows(out / "table1.csv")
    assert list(rows[0]) == list(CSV_HEADER)
    rows = [r for r in rows if r["status"] != "paper"]
    assert [(r["row"], r["metric"], r["status"]) for r in rows] == [
        ("GC-MVSNet", m, "ok") for m in ("acc", "comp", "overall")
    ]
    for r in rows:
        assert float(r["value"]) == pytest.approx(record["metrics"][r["metric"]], rel=1e-5)
        assert r["synthetic"] == "true" and r["unit"] == "mm"
    overall = {r["metric"]: float(r["value"]) for r in rows}
    assert overall["overall"] == pytest.approx((overall["acc"] + overall["comp"]) / 2, rel=1e-5)
    markdown = (out / "table1.md").read_text()
    assert "Synthetic numbers" in markdown and "Epoch selection `test`" in markdown
    assert "| MVSNet | – | paper | – | 0.396 |" in markdown  # the peers' rows, as the paper prints them

    # the clean protocol on the same job: the finished training is kept, every epoch is scored on the
    # validation scans (here the generated set's one scan), then only the chosen epoch on the test scans
    ckpt_times = {p.name: p.stat().st_mtime_ns for p in (run_dir / "0" / "checkpoints").iterdir()}
    (run_dir / "0" / "eval.json").unlink()
    proc = _cli(
        [
            "run",
            "table1",
            "--tiny",
            "--dir",
            str(run_dir),
            "--out",
            str(out),
            *light,
            "protocol.epoch_selection=val",
            "protocol.val_scenes=[scan1]",
        ],
        tmp_path,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert {p.name: p.stat().st_mtime_ns for p in (run_dir / "0" / "checkpoints").iterdir()} == ckpt_times
    clean = json.loads((run_dir / "0" / "eval.json").read_text())
    val = [json.loads(p.read_text()) for p in sorted((run_dir / "0" / "eval" / "epochs_val").glob("*.json"))]
    assert [v["epoch"] for v in val] == [1, 2]
    assert [v["scenes"][0]["scan"] for v in val] == [1, 1] and clean["epoch_selection"] == "val"
    chosen = min(val, key=lambda v: (v["metrics"]["overall"], v["epoch"]))
    assert clean["metrics"]["epoch"] == chosen["epoch"] and clean["checkpoint"] == chosen["checkpoint"]
    assert [row["scan"] for row in clean["scenes"]] == [1]
    assert (run_dir / "0" / "eval" / "fused" / "mvsnet001_l3.ply").is_file()  # the test scoring
    assert "Epoch selection `val`" in (out / "table1.md").read_text()

    # half finished: the job lost its record -> incomplete, listed; the CLI still writes the table
    (run_dir / "0" / "eval.json").unlink()
    proc = _cli(["collect", "table1", str(run_dir), "--out", str(out)], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert [r["status"] for r in _rows(out / "table1.csv") if r["job"]] == ["incomplete"] * 3
    assert "job 0 (GC-MVSNet): **incomplete** — no eval.json (training finished)" in proc.stdout
    shutil.rmtree(run_dir / "0")
    proc = _cli(["collect", "table1", str(run_dir), "--out", str(out)], tmp_path)
    assert [r["status"] for r in _rows(out / "table1.csv") if r["job"]] == ["missing"] * 3


@pytest.mark.slow
def test_table1_scores_a_released_checkpoint_without_training(tmp_path, synthetic_cache):
    """`run table1 protocol.ckpt_path=CKPT`: no training; the given checkpoint, here random weights in the
    reference's released layout ({"model": state_dict}), scored once on the generated DTU test scan. The real
    variant's test settings are the paper's (864 x 1152, N = 5, DIR 1.6/0.7/0.3)."""
    import torch
    from hydra import compose, initialize_config_dir

    from gcmvs.models import GCMVSNet
    from gcmvs.models.reference import to_reference_state_dict

    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        protocol = compose("train", overrides=["+protocol=dtu"]).protocol
        preset = compose("test", overrides=[f"scenes={protocol.scenes}"])
    assert (list(preset.scenes.max_size), preset.scenes.num_views) == ([864, 1152], 5)
    assert list(preset.cascade.depth_interval_ratios) == [1.6, 0.7, 0.3] and len(preset.scenes.scenes) == 22

    torch.manual_seed(0)
    ckpt = tmp_path / "released" / "model_000009.ckpt"
    ckpt.parent.mkdir()
    torch.save({"epoch": 9, "model": to_reference_state_dict(GCMVSNet())}, ckpt)
    run_dir = tmp_path / "table1"
    proc = _cli(
        [
            "run",
            "table1",
            "--tiny",
            "--dir",
            str(run_dir),
            f"protocol.ckpt_path={ckpt}",
            f"paths.cache_dir={synthetic_cache}",
        ],
        tmp_path,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    job = run_dir / "0"
    assert not (job / "metrics.json").exists() and not (job / "checkpoints").exists()  # nothing trained
    record = json.loads((job / "eval.json").read_text())
    assert record["status"] == "ok" and record["checkpoint"] == str(ckpt) and "epochs" not in record
    assert set(record["metrics"]) == {"acc", "comp", "overall"}  # no epoch: one given checkpoint
    assert [row["scan"] for row in record["scenes"]] == [1]
    assert (job / "eval" / "fused" / "mvsnet001_l3.ply").is_file()
    ours = {r["metric"]: float(r["value"]) for r in _rows(run_dir / "table1.csv") if r["job"] == "0"}
    assert ours == pytest.approx(record["metrics"], rel=1e-5)
