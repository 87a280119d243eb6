"""Cluster life of training runs: a run continued in its folder keeps its wandb run (the id stored in the
folder, offline, no network), every sweep job has its own, and an interrupted ``-m`` sweep rerun with the same
``hydra.sweep.dir`` skips its finished jobs and resumes the interrupted one."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import compose_run
from test_kill import KILLED
from test_train_cli import LIGHT

pytestmark = pytest.mark.slow


def test_the_wandb_id_belongs_to_the_run_folder(tmp_path):
    from gcmvs.runs import WANDB_ID
    from gcmvs.train import _logger_run_id, wandb_run_id

    a, b = tmp_path / "a", tmp_path / "b"
    assert wandb_run_id(a, rank_zero=False) is None and not (a / WANDB_ID).exists()  # other ranks only read
    first = wandb_run_id(a, rank_zero=True)
    assert first.isalnum() and (a / WANDB_ID).read_text().strip() == first
    assert wandb_run_id(a, rank_zero=True) == wandb_run_id(a, rank_zero=False) == first  # the same folder
    assert wandb_run_id(b, rank_zero=True) != first  # another folder (another sweep job): its own run

    cfg = compose_run(["+experiment=smoke", "logger=wandb"], a)
    assert cfg.logger.wandb.resume == "allow" and cfg.logger.wandb.id is None
    assert _logger_run_id(cfg.logger.wandb, a, rank_zero=True) == {"id": first}
    pinned = compose_run(["+experiment=smoke", "logger=wandb", "+logger.wandb.id=mine"], a)
    assert _logger_run_id(pinned.logger.wandb, a, rank_zero=True) == {}  # an id given by the user wins
    assert _logger_run_id(compose_run(["+experiment=smoke"], a).logger.csv, a, rank_zero=True) == {}


def _offline_runs(job: Path) -> list[str]:
    """The ids of the wandb offline runs in a job folder (``wandb/offline-run-<time>-<id>``)."""
    return sorted(p.name.rsplit("-", 1)[1] for p in (job / "wandb").glob("offline-run-*"))


def _record(job: Path) -> dict:
    return json.loads((job / "metrics.json").read_text())


def test_interrupted_sweep_resumes_in_its_folder_with_its_wandb_runs(tmp_path, synthetic_cache):
    from cli_inputs import run_module

    sweep = tmp_path / "sweep"
    args = [
        "-m",
        *LIGHT,
        "gc.max_penalty=2,3",
        "logger=wandb",
        f"hydra.sweep.dir={sweep}",
        f"paths.cache_dir={synthetic_cache}",
    ]
    # killed (the whole process group) in job 1 after its step-2 checkpoint, as it saves its epoch end
    proc = run_module(
        "gcmvs.train",
        args,
        tmp_path,
        kill_at=r"/1/checkpoints/\.(best|last|epoch000)\.ckpt",
        watch=sweep,
        log=tmp_path / "writes.txt",
        timeout=900,
    )
    assert proc.returncode == KILLED, proc.stderr[-3000:]
    assert _record(sweep / "0")["status"] == "finished" and _record(sweep / "1")["status"] == "running"
    # what job 0 made (Hydra rewrites its own .hydra/ records and appends to the job log on every launch)
    finished = {
        p: p.stat().st_mtime_ns
        for p in (sweep / "0").rglob("*")
        if p.is_file() and ".hydra" not in p.parts and p.suffix != ".log"
    }
    assert sweep / "0" / "checkpoints" / "last.ckpt" in finished

    again = run_module("gcmvs.train", args, tmp_path, timeout=900)  # same command, same hydra.sweep.dir
    log = again.stdout + again.stderr
    assert again.returncode == 0, log[-3000:]
    assert f"{sweep / '0'}: finished by an earlier launch of this sweep (step 3); skipped" in log
    assert f"resuming from {sweep / '1' / 'checkpoints' / 'step00000002.ckpt'}" in log
    assert _record(sweep / "1")["status"] == "finished" and _record(sweep / "1")["step"] == 3
    changed = sorted(str(p) for p, t in finished.items() if p.stat().st_mtime_ns != t)
    assert not changed, f"the finished job was redone: {changed}"
    assert not (sweep / "0" / "error.log").exists()

    ids = [(sweep / j / "wandb_id.txt").read_text().strip() for j in ("0", "1")]
    assert ids[0] != ids[1]  # one wandb run per job
    assert _offline_runs(sweep / "0") == [ids[0]]  # skipped: not logged again
    assert _offline_runs(sweep / "1") == [ids[1], ids[1]]  # the resumed job continued its own run
