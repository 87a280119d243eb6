"""The notebooks in ``notebooks/``: stored without outputs, and executed (nbclient, the ``python3`` kernel,
from the repository root) on inputs written here in the contract formats — collected ablation tables, study
curves, and a run folder with a checkpoint and a fused cloud — each producing its figures; plus the readers
they share (``gcmvs.notebook_utils``) against hand-written files and a naive reference."""

from __future__ import annotations

import math
import shutil
import statistics

import nbformat
import numpy as np
import pytest
import torch
from nbclient import NotebookClient

from conftest import REPO, compose_run
from gcmvs.fusion.ply import write_ply
from gcmvs.notebook_utils import (
    CURVES_HEADER,
    TABLE_HEADER,
    input_path,
    newest_run,
    read_curves,
    read_table,
    run_config,
    seed_bands,
)

NOTEBOOKS = REPO / "notebooks"
#: notebook -> the environment variable of its first cell
INPUTS = {"ablations": "GCMVS_RESULTS", "convergence": "GCMVS_STUDIES", "inspect": "GCMVS_RUN_DIR"}
# a light run config: N = 2, M = 2, 8 planes per stage, plain features (the notebook runs one forward pass)
SMOKE = [
    "+experiment=smoke",
    "data.num_views_net=2",
    "gc.num_gc_views=2",
    "model.ndepths=[8,8,8]",
    "model.feature=plain",
]


def _write_csv(path, header, lines):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join([",".join(header), *(",".join(map(str, line)) for line in lines)]) + "\n")
    return path


def _execute(name: str, monkeypatch, **env) -> nbformat.NotebookNode:
    for key, value in env.items():
        monkeypatch.setenv(key, str(value))
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    NotebookClient(
        nb,
        timeout=120,
        kernel_name="python3",  # seconds per cell
        resources={"metadata": {"path": str(REPO)}},
    ).execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.execution_count is not None for c in code)
    assert not [o for c in code for o in c.outputs if o.output_type == "error"]
    return nb


def _images(nb) -> int:
    return sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code" for o in c.outputs)


def _text(nb) -> str:
    return "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)


# --- stored notebooks
@pytest.mark.parametrize("path", sorted(NOTEBOOKS.glob("*.ipynb")), ids=lambda p: p.name)
def test_stored_notebook_is_valid_and_has_no_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code), path.name
    assert nb.metadata.kernelspec.name == "python3"
    assert INPUTS[path.stem] in code[0].source  # the first cell names its input and how to override it


def test_every_notebook_is_stored():
    assert sorted(p.stem for p in NOTEBOOKS.glob("*.ipynb")) == sorted(INPUTS)


# --- executed notebooks
def test_ablations_notebook_plots_every_table(tmp_path, monkeypatch):
    lines = [
        ("table1", "gc_mvsnet", 0, "ok", "acc", 91.5, 0.330, "mm", "lower", "true"),
        ("table1", "gc_mvsnet", 0, "ok", "comp", 80.25, 0.260, "mm", "lower", "true"),
        ("table1", "casmvsnet", 1, "failed", "acc", "", 0.325, "mm", "lower", "true"),
        ("table1", "casmvsnet", 1, "failed", "comp", "", 0.385, "mm", "lower", "true"),
    ]
    _write_csv(tmp_path / "table1.csv", TABLE_HEADER, lines)
    (tmp_path / "table1.md").write_text("| row | acc |\n|---|---|\n| gc_mvsnet | 91.5 |\n")
    no_paper = [
        ("dir", f"ratio_{r}", i, "ok", "overall", 90 - i, "", "mm", "lower", "true")
        for i, r in enumerate((1.6, 2.0))
    ]
    _write_csv(tmp_path / "dir.csv", TABLE_HEADER, no_paper)
    real = [
        ("table4", f"M={m}", i, "ok", "overall", 0.3 + i / 100, 0.32 - i / 100, "mm", "lower", "false")
        for i, m in enumerate((4, 6, 8))
    ]
    _write_csv(tmp_path / "table4.csv", TABLE_HEADER, real)
    (tmp_path / "table4").mkdir()  # the tiny runs' folders sit beside the collected files
    nb = _execute("ablations", monkeypatch, GCMVS_RESULTS=tmp_path)
    assert _images(nb) == 3
    assert "3 table(s)" in _text(nb) and "table1, table4, dir" in _text(nb)  # the paper's order


def test_convergence_notebook_plots_every_study(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    metrics = ("val/abs_err_mm", "val/loss")
    conv = [
        ("convergence", v, s, step, m, rng.uniform(1, 9))
        for v in ("gc", "no_gc")
        for s in (0, 1)
        for step in (10, 20, 30)
        for m in metrics
    ]
    stab = [
        ("stability", "gc", s, step, "val/abs_err_mm", rng.uniform(1, 9))
        for s in (0, 1, 2)
        for step in (10, 20)
        if (s, step) != (2, 20)
    ]  # one seed stopped early
    _write_csv(tmp_path / "convergence" / "curves.csv", CURVES_HEADER, conv)
    _write_csv(tmp_path / "stability" / "curves.csv", CURVES_HEADER, stab)
    nb = _execute("convergence", monkeypatch, GCMVS_STUDIES=tmp_path)
    assert _images(nb) == 2


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory, synthetic_cache):
    """What the inspect notebook reads of a ``gcmvs.train`` run folder, without training (tests/test_train*
    train): the config as the training's own run-folder step writes it, a seeded random network of that
    config, ``metrics.json``, a fused cloud under ``reconstruction/fused``; and a DTU ground-truth root."""
    from hydra.utils import instantiate

    from gcmvs.atomic import write_json
    from gcmvs.models.reference import save_gcmvs_checkpoint
    from gcmvs.train import prepare_run_dir

    base = tmp_path_factory.mktemp("inspect")
    run_dir = base / "runs" / "2024-01-01_00-00-00"
    cfg = compose_run(SMOKE, run_dir, synthetic_cache)
    prepare_run_dir(cfg, run_dir, rank_zero=True)
    instantiate(cfg.data).prepare_data()  # the scans, generated here rather than inside the kernel
    torch.manual_seed(0)
    (run_dir / "checkpoints").mkdir()
    save_gcmvs_checkpoint(instantiate(cfg.model), run_dir / "checkpoints" / "best.ckpt")
    write_json(run_dir / "metrics.json", {"status": "finished"})
    rng = np.random.default_rng(0)
    stl = rng.uniform(-50, 50, (3000, 3)) * [1, 1, 0.2] + [0, 0, 600]
    write_ply(base / "gt" / "Points" / "stl" / "stl001_total.ply", stl, np.zeros((3000, 3), np.uint8))
    fused = stl[:800] + rng.normal(0, 1, (800, 3))
    write_ply(
        run_dir / "reconstruction" / "fused" / "mvsnet001_l3.ply",
        fused,
        rng.integers(0, 255, (800, 3), dtype=np.uint8),
    )
    return run_dir, base / "gt", synthetic_cache


def test_inspect_notebook_shows_stages_consistency_and_clouds(run_folder, monkeypatch):
    run_dir, gt, _ = run_folder
    nb = _execute("inspect", monkeypatch, GCMVS_RUN_DIR=run_dir.parent, GCMVS_DTU_GT=gt)
    assert _images(nb) == 3  # depth_figure, the inconsistency masks, the fused cloud beside the GT
    assert f"run {run_dir}" in _text(nb) and "M = 2 GC source views" in _text(nb)


def test_run_config_resolves_the_run_paths(run_folder, tmp_path, monkeypatch):
    run_dir, _, cache = run_folder
    monkeypatch.chdir(tmp_path)
    cfg = run_config(run_dir)
    assert cfg.paths.output_dir == str(run_dir.resolve()) and cfg.paths.root_dir == str(tmp_path)
    assert cfg.data.cache_dir == str(cache) and cfg.data.num_gc_views == 2
    (run_dir / ".hydra").mkdir()  # where Hydra records the working directory the run was started in
    (run_dir / ".hydra" / "hydra.yaml").write_text(f"hydra:\n  runtime:\n    cwd: {run_dir.parents[1]}\n")
    try:
        cfg = run_config(run_dir)
    finally:
        shutil.rmtree(run_dir / ".hydra")
    assert cfg.paths.root_dir == str(run_dir.parents[1]) and cfg.paths.log_dir == f"{run_dir.parents[1]}/logs"
    with pytest.raises(FileNotFoundError, match="not a gcmvs.train run folder"):
        run_config(run_dir / "checkpoints")


# --- the shared readers
def test_input_path_env_default_and_message(tmp_path, monkeypatch):
    (tmp_path / "pyproject.toml").write_text("")
    (tmp_path / "outputs" / "studies").mkdir(parents=True)
    (tmp_path / "notebooks").mkdir()
    monkeypatch.chdir(tmp_path / "notebooks")  # Jupyter started in notebooks/: defaults still from the root
    monkeypatch.delenv("GCMVS_STUDIES", raising=False)
    assert input_path("GCMVS_STUDIES", "outputs/studies", "studies", "x") == tmp_path / "outputs" / "studies"
    with pytest.raises(FileNotFoundError, match=r"outputs/demo/runs does not exist .*Run `make demo` first"):
        input_path("GCMVS_RUN_DIR", "outputs/demo/runs", "training runs", "make demo")
    monkeypatch.setenv("GCMVS_STUDIES", str(tmp_path / "elsewhere"))
    with pytest.raises(FileNotFoundError, match=r"elsewhere does not exist \(from \$GCMVS_STUDIES\)"):
        input_path("GCMVS_STUDIES", "outputs/studies", "studies", "x")


def test_newest_run(tmp_path):
    for name in ("2024-01-02_00-00-00", "2024-01-01_00-00-00", "2024-01-03_00-00-00"):
        (tmp_path / name).mkdir()
    (tmp_path / "2024-01-02_00-00-00" / "metrics.json").write_text("{}")
    (tmp_path / "2024-01-01_00-00-00" / "metrics.json").write_text("{}")
    assert newest_run(tmp_path) == tmp_path / "2024-01-02_00-00-00"  # the newest *with* a record
    assert newest_run(tmp_path / "2024-01-01_00-00-00") == tmp_path / "2024-01-01_00-00-00"
    with pytest.raises(FileNotFoundError, match="no run folder"):
        newest_run(tmp_path / "2024-01-03_00-00-00")


def test_read_table_parses_and_names_bad_lines(tmp_path):
    path = _write_csv(
        tmp_path / "t.csv",
        TABLE_HEADER,
        [
            ("table4", "M=4", 0, "ok", "overall", 0.5, "", "mm", "lower", "false"),
            ("table4", "M=6", 1, "missing", "overall", "", 0.31, "mm", "lower", "true"),
        ],
    )
    rows = read_table(path)
    assert [(r["value"], r["paper"], r["synthetic"], r["status"]) for r in rows] == [
        (0.5, None, False, "ok"),
        (None, 0.31, True, "missing"),
    ]
    bad = _write_csv(
        tmp_path / "bad.csv", TABLE_HEADER, [("t", "r", 0, "done", "m", 1, 1, "mm", "lower", "true")]
    )
    with pytest.raises(ValueError, match=r"bad.csv, line 2: status must be one of ok, failed"):
        read_table(bad)
    header = _write_csv(tmp_path / "h.csv", TABLE_HEADER[:-1], [])
    with pytest.raises(ValueError, match=r"h.csv: header must be table,row,.*,synthetic, got table,"):
        read_table(header)


def test_read_curves_names_bad_numbers(tmp_path):
    path = _write_csv(
        tmp_path / "c.csv",
        CURVES_HEADER,
        [("s", "v", 0, 10, "val/loss", 1.5), ("s", "v", 0, "x", "val/loss", 1.5)],
    )
    with pytest.raises(ValueError, match=r"c.csv, line 3: step must be an integer, got 'x'"):
        read_curves(path)
    with pytest.raises(FileNotFoundError, match="no such file"):
        read_curves(tmp_path / "none.csv")


def test_seed_bands_match_a_naive_reference(tmp_path):
    rng = np.random.default_rng(1)
    lines = [
        ("s", v, seed, step, m, rng.normal())
        for v in ("a", "b")
        for seed in range(3)
        for step in (5, 10, 15)
        for m in ("val/loss", "val/abs_err_mm")
    ]
    lines.append(("s", "a", 0, 5, "val/loss", 7.0))  # a resumed run logs step 5 again: the last one counts
    lines += [("s", "b", 3, 10, "val/loss", "nan"), ("s", "b", 4, 20, "val/loss", 2.5)]  # NaN; a lone seed
    bands = seed_bands(read_curves(_write_csv(tmp_path / "c.csv", CURVES_HEADER, lines)))
    for (variant, metric), band in bands.items():
        latest = {}
        for _, v, seed, step, m, value in lines:
            if (v, m) == (variant, metric):
                latest[(step, seed)] = float(value)
        steps = sorted({step for step, _ in latest})
        assert band["step"].tolist() == steps
        for i, step in enumerate(steps):
            values = [x for (st, _), x in latest.items() if st == step and math.isfinite(x)]
            assert band["n"][i] == len(values)
            assert band["mean"][i] == pytest.approx(statistics.fmean(values))
            assert band["std"][i] == pytest.approx(statistics.stdev(values) if len(values) > 1 else 0.0)
    assert bands[("a", "val/loss")]["n"][0] == 3 and bands[("b", "val/loss")]["n"].tolist() == [3, 3, 3, 1]
