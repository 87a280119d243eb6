"""The user's commands through the real command line (``python -m gcmvs.train`` in a subprocess): a smoke run,
a 2-point sweep, a refused DDP sweep, a SIGKILLed run that resumes to the same weights as an uninterrupted
one, and a 2-process CPU DDP validation equal to the 1-process one."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from conftest import run_cli
from gcmvs.data.synthetic import GENERATOR_VERSION
from gcmvs.models.checkpoint import load_model

pytestmark = pytest.mark.slow

# a faster smoke: N = 2, M = 2 (3 views in validation), 8 planes per stage, plain features (the deformable
# convolutions are most of a CPU step; the tests using LIGHT are about the runs, not the feature network)
LIGHT = [
    "+experiment=smoke",
    "data.num_views_net=2",
    "gc.num_gc_views=2",
    "model.ndepths=[8,8,8]",
    "model.feature=plain",
]


def _record(run_dir: Path) -> dict:
    return json.loads((run_dir / "metrics.json").read_text())


def test_smoke_run_leaves_checkpoint_metrics_and_figure(tmp_path, synthetic_cache):
    run_dir = tmp_path / "run"
    args = ["+experiment=smoke", f"hydra.run.dir={run_dir}", f"paths.cache_dir={synthetic_cache}"]
    proc = run_cli(args, tmp_path)
    record = _record(run_dir)
    assert record["status"] == "finished" and record["step"] == 3
    assert record["best"]["value"] == pytest.approx(record["final"]["val/abs_err_mm"])
    assert {"val/pct_err_above_2mm", "val/stage3/mean_penalty", "train/loss"} <= set(record["final"])
    for name in ("last.ckpt", "best.ckpt", "epoch000.ckpt", "step00000002.ckpt"):
        assert (run_dir / "checkpoints" / name).is_file(), name
    assert (run_dir / "csv" / "metrics.csv").is_file() and list((run_dir / "images").glob("val_*.png"))
    assert "final validation: abs_err_mm" in proc.stdout + proc.stderr
    model = load_model(run_dir / "checkpoints" / "last.ckpt")
    assert type(model).__name__ == "GCMVSNet" and model.ndepths == (16, 8, 8)

    again = run_cli(args, tmp_path, check=False)  # the same command in the same folder: never overwritten
    assert again.returncode == 1
    assert "holds a finished run" in again.stderr and "Traceback" not in again.stderr
    assert _record(run_dir)["status"] == "finished"


def test_two_point_sweep_leaves_two_runs(tmp_path, synthetic_cache):
    sweep = tmp_path / "sweep"
    run_cli(
        [
            "-m",
            *LIGHT,
            "gc.max_penalty=2,3",
            f"hydra.sweep.dir={sweep}",
            f"paths.cache_dir={synthetic_cache}",
        ],
        tmp_path,
    )
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir() and p.name.isdigit())
    assert [p.name for p in jobs] == ["0", "1"]
    for job, penalty in zip(jobs, (2, 3), strict=True):
        assert _record(job)["status"] == "finished" and (job / "checkpoints" / "last.ckpt").is_file()
        assert f"gc.max_penalty={penalty}" in (job / ".hydra" / "overrides.yaml").read_text()
    # The override reached the loss. At step 0 both jobs have the same seeded weights and the same batch, so
    # they find the same pixels inconsistent (equal shares), and ξp − 1 = count·(max_penalty − 1)/M doubles
    # from max_penalty 2 to 3: ξ̄(3) − 1 = 2·(ξ̄(2) − 1).
    # Error model: ξ̄ and the share are float32 means over the ≤ 128·160 pixels of a stage (pairwise sums:
    # ≲ log2(n) ≈ 15 roundings of eps ≈ 1.19e-7, relative to the value); ξ̄ − 1 then carries an absolute error
    # ≤ 16·eps·ξ̄, so the identity holds to 2·16·eps·(ξ̄(3) + 2·ξ̄(2)).
    eps = torch.finfo(torch.float32).eps
    two, three = (_first_train_step(job) for job in jobs)
    for stage in ("stage1", "stage2", "stage3"):
        xi2, xi3 = two[f"train/{stage}/mean_penalty"], three[f"train/{stage}/mean_penalty"]
        assert xi2 - 1 > 0.01, stage  # some pixels are inconsistent, or the identity says nothing
        assert abs((xi3 - 1) - 2 * (xi2 - 1)) <= 2 * 16 * eps * (xi3 + 2 * xi2), stage
        share = f"train/{stage}/gc_inconsistent_frac"
        assert three[share] == pytest.approx(two[share], rel=2 * 16 * eps, abs=0), stage


def _first_train_step(run_dir: Path) -> dict[str, float]:
    """The ``train/`` values logged at step 0 in the run's CSV log."""
    with (run_dir / "csv" / "metrics.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["step"] == "0"]
    return {k: float(v) for r in rows for k, v in r.items() if k.startswith("train/") and v != ""}


def test_ddp_inside_a_sweep_is_refused(tmp_path, synthetic_cache):
    proc = run_cli(
        [
            "-m",
            *LIGHT,
            "trainer=ddp_cpu",
            "gc.max_penalty=2,3",
            f"hydra.sweep.dir={tmp_path / 's'}",
            f"paths.cache_dir={synthetic_cache}",
        ],
        tmp_path,
        check=False,
    )
    assert proc.returncode != 0
    assert "cannot run inside a -m sweep" in proc.stderr
    assert not list((tmp_path / "s").glob("*/checkpoints"))


def test_missing_root_is_one_clear_line(tmp_path):
    proc = run_cli(
        ["+experiment=dtu_m8", "trainer=cpu", f"hydra.run.dir={tmp_path / 'run'}"], tmp_path, check=False
    )
    assert proc.returncode == 1
    assert "gcmvs.train: error: data.root" in proc.stderr and "Traceback" not in proc.stderr


def _weights(ckpt: Path) -> dict:
    return torch.load(ckpt, map_location="cpu", weights_only=False)


def test_sigkill_then_rerun_ends_with_the_uninterrupted_weights(tmp_path, synthetic_cache):
    args = [
        *LIGHT,
        "trainer.max_epochs=2",
        "trainer.limit_train_batches=4",
        "trainer.limit_val_batches=1",
        "callbacks.steps.every_n_train_steps=2",
        "trainer.deterministic=true",
        f"paths.cache_dir={synthetic_cache}",
    ]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    run_cli([*args, f"hydra.run.dir={whole}"], tmp_path)

    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcmvs.train", *args, f"hydra.run.dir={killed}"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    step2 = killed / "checkpoints" / "step00000002.ckpt"  # mid-epoch: 4 batches per epoch
    deadline = time.monotonic() + 240
    while not step2.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert step2.exists(), "the run ended before its first step checkpoint"
    assert _record(killed)["status"] == "running"  # killed: no chance to say anything else

    resumed = run_cli([*args, f"hydra.run.dir={killed}"], tmp_path)  # the same command again
    assert "resuming from" in resumed.stdout + resumed.stderr
    a, b = _weights(killed / "checkpoints" / "last.ckpt"), _weights(whole / "checkpoints" / "last.ckpt")
    assert a["global_step"] == b["global_step"] == 8
    assert a["lr_schedulers"][0]["last_epoch"] == b["lr_schedulers"][0]["last_epoch"]
    assert a["state_dict"].keys() == b["state_dict"].keys()
    worst = max(
        (a["state_dict"][k].double() - b["state_dict"][k].double()).abs().max().item()
        for k in a["state_dict"]
    )
    assert worst <= 1e-6
    assert _record(killed)["status"] == "finished"


def test_two_process_ddp_validation_equals_one_process(tmp_path, synthetic_cache):
    args = [
        *LIGHT,
        "train=false",
        "data.val_lights=[3]",
        "trainer.limit_val_batches=null",
        f"paths.cache_dir={synthetic_cache}",
    ]
    # One thread in every process. Lightning gives each of the 2 DDP processes cores // 2 threads, and a
    # different thread count can pick a different reduction order inside the convolutions: a few ulps in a
    # depth, amplified by the cascade, flip pixels that sit at a consistency or error threshold (2 of ~10^5
    # judged pairs on an AVX2 CPU). With the same thread count each sample goes through the same kernels in
    # both runs and every per-sample value (the thresholded counts included) is bitwise the same.
    single = {"OMP_NUM_THREADS": "1"}
    run_cli([*args, f"hydra.run.dir={tmp_path / 'one'}"], tmp_path, env=single)
    run_cli([*args, "trainer=ddp_cpu", f"hydra.run.dir={tmp_path / 'two'}"], tmp_path, env=single)
    one, two = _record(tmp_path / "one"), _record(tmp_path / "two")
    assert one["status"] == two["status"] == "validated"
    keys = [k for k in one["final"] if k.startswith("val/")]
    assert "val/abs_err_mm" in keys and set(keys) == {k for k in two["final"] if k.startswith("val/")}
    # Error model: what differs is only the order of the float32 sums of the sum-reduced metric states (one
    # sequence of 16 batches, or two partial sums of 8 all-reduced). A sum of n non-negative float32 terms
    # is within (n − 1)·eps of the exact sum, eps = 2^-23 ≈ 1.19e-7: two orders differ by < 2·16·eps ≈ 3.8e-6
    # relative (the weights are integer counts, exact).
    rel = 2 * 16 * torch.finfo(torch.float32).eps
    for key in keys:
        assert two["final"][key] == pytest.approx(one["final"][key], rel=rel, abs=0), key


def test_demo_trains_through_the_entry_point_and_reports(tmp_path, monkeypatch, capsys):
    from gcmvs import demo

    tiny = {"height": 64, "width": 80, "views": 3, "scenes": 1}
    monkeypatch.setattr(
        demo,
        "DEMO_DATASETS",
        {
            # the training data: a size the cascade takes (multiples of 32), 1 + max(N - 1, M) = 5 views
            "dtu_train": {"fmt": "dtu", "height": 128, "width": 160, "views": 5, "scenes": 1},
            "dtu_test": {"fmt": "dtu_test", **tiny},
            "blendedmvs": {"fmt": "blendedmvs", **tiny, "scenes": 2},
            "tnt": {"fmt": "tnt", **tiny},
        },
    )
    demo.main(
        [
            "--cache",
            str(tmp_path / "demo"),
            "--outputs",
            str(tmp_path / "out"),
            "trainer.max_epochs=2",
            "trainer.limit_train_batches=1",
            "trainer.limit_val_batches=1",
            "model.ndepths=[8,8,8]",
        ]
    )
    out = capsys.readouterr().out
    run_dir = next((tmp_path / "out" / "runs").iterdir())
    assert _record(run_dir)["status"] == "finished"
    assert "validation abs_err_mm" in out and str(run_dir / "checkpoints" / "last.ckpt") in out
    assert str(next((run_dir / "images").glob("val_epoch001_*.png"))) in out
    assert (tmp_path / "out" / "preview.png").is_file()
    recon = run_dir / "reconstruction"  # the checkpoint through gcmvs.test, fusion and the DTU scorer
    assert len(list((recon / "depth" / "scan1" / "depth_est").glob("*.pfm"))) == 3
    assert f"depth maps {recon / 'depth'}" in out
    # trained on the demo's own dtu_train (generated once, before the preview), not on a second copy
    assert [p.name for p in (tmp_path / "demo").glob("dtu_s*")] == [
        f"dtu_s1_v5_128x160_seed0_g{GENERATOR_VERSION}"
    ]
    table = out[out.index("[demo] before / after") :].splitlines()
    assert table[2].split()[:6] == ["before", "(issue", "18)", "1,345", "8.06", "8.06"]
    assert table[3].split()[:2] == ["this", "run"] and "[demo] time: datasets and preview" in out


def test_demo_table_sets_the_run_beside_the_before_row():
    from gcmvs.demo import comparison_table

    rows = [
        {"scan": 1, "n_points": 20345, "overall": 3.126},
        {"scan": 2, "n_points": 0, "overall": float("nan")},  # fusion kept nothing: scored NaN
    ]
    head, before, after = comparison_table(rows, before={1: (1345, 8.06), 2: (1280, 8.42)})
    assert head.split() == [
        *"scan1 points scan1 overall mm scan2 points scan2 overall mm".split(),
        "mean",
        "overall",
        "mm",
    ]
    assert before.split() == ["before", "(issue", "18)", "1,345", "8.06", "1,280", "8.42", "8.24"]
    assert after.split() == ["this", "run", "20,345", "3.13", "0", "nan", "nan"]
    # a scan the before row does not have: dashes, and no mean over a subset of the scans
    _, before, _ = comparison_table(
        rows[:1] + [{"scan": 3, "n_points": 5, "overall": 1.0}], before={1: (1, 2.0)}
    )
    assert before.split()[-3:] == ["-", "-", "-"]
