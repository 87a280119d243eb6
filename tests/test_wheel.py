"""A built wheel works from any folder: ``pip wheel`` of the repository, installed with ``pip install
--target`` into a temporary folder, then the commands run from another temporary folder with only that folder
on the path (no checkout, no ``src/``): the configs and the paper tables come from the wheel's copies:
``--cfg job``, a user's config folder on Hydra's search path, a table's dry run and the smoke experiment
itself (smaller)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
# what a wheel is built from (pyproject.toml and setup.py say what goes in); copied, so that the build
# leaves nothing (build/, *.egg-info) in the checkout
SOURCES = ("pyproject.toml", "setup.py", "README.md", "src", "conf", "experiments/paper_tables.yaml")
# the smoke experiment, smaller: 2 scans of 3 views, N = M = 2, 8 planes per stage, 1 step, 1 validation batch
SMALL = [
    "data.scenes=2",
    "data.views=3",
    "data.lights=[0]",
    "data.val_lights=[0]",
    "data.num_views_net=2",
    "gc.num_gc_views=2",
    "model.ndepths=[8,8,8]",
    "trainer.limit_train_batches=1",
    "trainer.limit_val_batches=1",
]


def _run(args: list[str], cwd: Path, site: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site), "PYTHONUNBUFFERED": "1", "HYDRA_FULL_ERROR": "0"}
    proc = subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    if proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(args)} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
        )
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The repository's wheel (built offline with this environment's setuptools), installed into a folder."""
    base = tmp_path_factory.mktemp("wheel")
    source = base / "source"
    for name in SOURCES:
        target = source / name
        target.parent.mkdir(parents=True, exist_ok=True)
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, target, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy2(REPO / name, target)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(base / "dist"), str(source)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = (base / "dist").glob("gcmvs-*.whl")
    site = base / "site"
    subprocess.run(
        [*pip, "install", "--no-deps", "--no-compile", "--target", str(site), str(wheel)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    return site


def test_wheel_holds_every_config(installed):
    conf = installed / "gcmvs" / "conf"
    shipped = {p.relative_to(conf) for p in conf.rglob("*.yaml")}
    assert shipped == {p.relative_to(REPO / "conf") for p in (REPO / "conf").rglob("*.yaml")}
    assert (installed / "gcmvs" / "experiments" / "paper" / "paper_tables.yaml").read_bytes() == (
        REPO / "experiments" / "paper_tables.yaml"
    ).read_bytes()


def test_installed_wheel_runs_from_any_folder(installed, tmp_path):
    away = tmp_path / "elsewhere"
    away.mkdir()
    where = _run(
        [
            "-c",
            "import gcmvs, gcmvs.config as c; print(gcmvs.__file__); print(c.CONF_DIR); "
            "print(c.PAPER_TABLES)",
        ],
        away,
        installed,
    )
    assert [Path(line).is_relative_to(installed) for line in where.stdout.split()] == [True] * 3

    job = yaml.safe_load(
        _run(["-m", "gcmvs.train", "+experiment=smoke", "--cfg", "job"], away, installed).stdout
    )
    assert job["tags"] == ["smoke"] and job["trainer"]["limit_train_batches"] == 3
    assert job["data"]["_target_"] == "gcmvs.data.datamodules.SyntheticDTUDataModule"

    # a user's own config folder, added to Hydra's search path
    mine = tmp_path / "my_conf"
    (mine / "experiment").mkdir(parents=True)
    (mine / "experiment" / "mine.yaml").write_text(
        "# @package _global_\ndefaults:\n  - smoke\n\ntags: [mine]\n"
    )
    job = yaml.safe_load(
        _run(
            ["-m", "gcmvs.train", "+experiment=mine", f"hydra.searchpath=[file://{mine}]", "--cfg", "job"],
            away,
            installed,
        ).stdout
    )
    assert job["tags"] == ["mine"] and job["trainer"]["limit_train_batches"] == 3  # smoke's, from the wheel

    # the paper tables and the sweeps come from the wheel too
    dry = _run(
        ["-m", "gcmvs.experiments", "run", "table3", "--tiny", "--dry-run", "--dir", "t3"], away, installed
    ).stdout
    assert [line.split("job ")[1][:2] for line in dry.splitlines() if "] job " in line] == ["0:", "1:"]
    assert not (away / "t3").exists()

    run_dir = away / "run"
    _run(["-m", "gcmvs.train", "+experiment=smoke", *SMALL, f"hydra.run.dir={run_dir}"], away, installed)
    record = json.loads((run_dir / "metrics.json").read_text())
    assert record["status"] == "finished" and record["step"] == 1
    assert (run_dir / "checkpoints" / "last.ckpt").is_file() and (away / "cache").is_dir()
