"""gcmvs.train in this process: every experiment runs (fast_dev_run on synthetic roots in its layout), every
sweep composes into the jobs of its paper table, bad input stops before training with a message that says
what to fix, and a non-finite loss stops the run naming the batch and the last good checkpoint."""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from conftest import CONF, compose_run, run_inprocess
from gcmvs.config import ConfigError
from gcmvs.data.errors import DatasetLayoutError, MVSFormatError
from gcmvs.lit.module import NonFiniteLossError
from gcmvs.train import _user_message, run

FAST = ["trainer=cpu", "trainer.fast_dev_run=true", "data.num_workers=0", "data.batch_size=1"]
SYNTH_SCANS = ["data.train_scans=[1,2]", "data.val_scans=[3]"]


def _metrics(run_dir: Path) -> dict:
    return json.loads((run_dir / "metrics.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize(
    ("experiment", "data", "monitor"),
    [
        ("smoke", None, "val/abs_err_mm"),
        ("synthetic_demo", None, "val/abs_err_mm"),
        ("dtu_m8", "dtu", "val/abs_err_mm"),
        ("dtu_reference_script", "dtu", "val/abs_err_mm"),
        ("bld_finetune", "blendedmvs", "val/epe_intervals"),
        ("tnt_finetune", "blendedmvs", "val/epe_intervals"),
    ],
)
def test_every_experiment_runs(
    experiment, data, monitor, tmp_path, synthetic_roots, synthetic_cache, random_weights, monkeypatch
):
    overrides = [f"+experiment={experiment}", *FAST]
    if data:
        overrides.append(f"data.root={synthetic_roots[data]}")
    if data == "dtu":  # the synthetic root has scans 1-3, not the reference's lists
        overrides += ["data.train_scans=[1,2]", "data.val_scans=[3]"]
    if experiment.endswith("finetune"):
        overrides.append(f"init_ckpt={random_weights}")
    cfg = compose_run(overrides, tmp_path / "run", synthetic_cache)
    seen = _spy_on_fit(monkeypatch)
    run(cfg)
    record = _metrics(tmp_path / "run")
    assert record["status"] == "finished"
    assert record["monitor"] == monitor
    assert math.isfinite(record["final"][monitor])
    assert record["run"]["experiment"] == experiment
    assert record["run"]["parameters"]["total"] > 900_000

    # The experiment's defining settings as they reach the network, the loss, the optimiser and the batches.
    module, train, val = seen["module"], seen["train"], seen["val"]
    group = seen["trainer"].optimizers[0].param_groups[0]
    n, m = cfg.data.num_views_net, cfg.gc.num_gc_views
    size = (cfg.data.height, cfg.data.width) if "height" in cfg.data else (128, 160)  # the roots' size
    reached = {
        "data.num_views_net": train["imgs"][0],
        "gc.num_gc_views": (module.loss.penalty.num_gc_views, train["src_depths"][0]),
        "gc.max_penalty": module.loss.penalty.max_penalty,
        "data.num_depth": train["depth_values"][0],
        "model.ndepths": [train["planes"][f"stage{k}"] for k in (1, 2, 3)],
        "model.per_sample_range": module.model.hparams["per_sample_range"],
        "module.lr": group["initial_lr"],
        "module.weight_decay": group["weight_decay"],
        "data.val_views": val["imgs"][0],
    }
    want = {
        "data.num_views_net": n,
        "gc.num_gc_views": (m, m),
        "gc.max_penalty": cfg.gc.max_penalty,
        "data.num_depth": cfg.data.num_depth,
        "model.ndepths": list(cfg.model.ndepths),
        "model.per_sample_range": cfg.model.per_sample_range,
        "module.lr": cfg.module.lr,
        "module.weight_decay": cfg.module.weight_decay,
        "data.val_views": 1 + max(n - 1, m) if cfg.data.val_views == "all" else n,
    }
    assert reached == want
    assert train["imgs"][-2:] == val["imgs"][-2:] == size
    # and the composed values are the experiment file's, where it sets them (the test's FAST overrides aside)
    own = OmegaConf.load(CONF / "experiment" / f"{experiment}.yaml")
    for key in want:
        if OmegaConf.select(own, key) is not None:
            assert OmegaConf.select(cfg, key) == OmegaConf.select(own, key), key


def _spy_on_fit(monkeypatch) -> dict:
    """Record the trainer and module of the next ``Trainer.fit`` and the shapes of the first training and
    validation batch the network sees (``imgs``, ``src_depths`` stage 3, ``depth_values``) with the
    hypothesis count of each stage it returns."""
    import lightning as L

    seen, fit = {}, L.Trainer.fit

    def spy(trainer, module, *args, **kwargs):
        seen.update(trainer=trainer, module=module)
        forward = module.model.forward

        def recording(batch):
            outputs = forward(batch)
            seen.setdefault(
                "train" if module.training else "val",
                {
                    "imgs": tuple(batch["imgs"].shape[1:]),
                    "src_depths": tuple(batch["src_depths"]["stage3"].shape[1:]),
                    "depth_values": tuple(batch["depth_values"].shape[1:]),
                    "planes": {k: out["depth_values"].shape[1] for k, out in outputs.items()},
                },
            )
            return outputs

        monkeypatch.setattr(module.model, "forward", recording)
        return fit(trainer, module, *args, **kwargs)

    monkeypatch.setattr(L.Trainer, "fit", spy)
    return seen


def _cfg(overrides: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("train", overrides=overrides.split())


def test_dtu_m8_is_the_paper_setting():
    cfg = _cfg("+experiment=dtu_m8")
    assert (cfg.data.num_views_net, cfg.data.num_gc_views, cfg.gc.num_gc_views) == (5, 8, 8)
    assert list(cfg.model.ndepths) == [48, 32, 8] and list(cfg.model.depth_interval_ratios) == [2.0, 0.8, 0.4]
    assert list(cfg.gc.pixel_thresh) == [1.0, 0.5, 0.25] and list(cfg.gc.depth_thresh) == [
        0.01,
        0.005,
        0.0025,
    ]
    assert cfg.gc.max_penalty == 2.0 and list(cfg.loss.stage_weights) == [1.0, 1.0, 2.0]
    assert (cfg.data.batch_size, cfg.trainer.max_epochs, cfg.module.lr) == (3, 9, 1e-3)
    assert (list(cfg.module.lr_milestones), cfg.module.lr_gamma) == ([8], 0.5)
    assert cfg.data.val_views == "all" and cfg.trainer.accelerator == "gpu"
    ref = _cfg("+experiment=dtu_reference_script")
    assert (ref.data.num_views_net, ref.gc.max_penalty, ref.data.batch_size, ref.trainer.max_epochs) == (
        3,
        3.0,
        1,
        36,
    )
    assert list(ref.module.lr_milestones) == [8, 12, 16, 20]
    bld = _cfg("+experiment=bld_finetune")
    assert (bld.data.num_views_net, bld.gc.num_gc_views, bld.data.num_depth, bld.trainer.max_epochs) == (
        5,
        8,
        128,
        10,
    )
    tnt = _cfg("+experiment=tnt_finetune")
    assert (tnt.data.num_views_net, tnt.gc.num_gc_views, tnt.data.num_depth, tnt.trainer.max_epochs) == (
        7,
        10,
        192,
        12,
    )
    assert bld.module.lr == tnt.module.lr == 1e-4


# --- sweeps: the jobs each +sweep= file launches, composed without running
def sweep_jobs(overrides: list[str]) -> list:
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=overrides, return_hydra_config=True)
        params = [f"{k}={v}" for k, v in cfg.hydra.sweeper.params.items()]
        jobs = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(params), None)[0]
        return [compose("train", overrides=[*overrides, *job]) for job in jobs]


TABLE5 = [
    ([4, 3, 2], [0.04, 0.03, 0.02]),
    ([3, 2.25, 1.5], [0.03, 0.0225, 0.015]),
    ([2, 1.5, 1.0], [0.02, 0.015, 0.01]),
    ([1, 0.8, 0.6], [0.01, 0.008, 0.006]),
    ([1, 0.5, 0.25], [0.01, 0.005, 0.0025]),
    ([0.8, 0.3, 0.2], [0.008, 0.003, 0.002]),
    ([0.5, 0.2, 0.1], [0.005, 0.002, 0.001]),
]


def test_sweeps_compose_into_their_tables():
    base = ["+experiment=dtu_ablation"]
    jobs = sweep_jobs([*base, "+sweep=table3"])
    assert [j.gc.max_penalty for j in jobs] == [3, 2]  # the paper's row order
    jobs = sweep_jobs([*base, "+sweep=table4"])
    assert [(j.gc.num_gc_views, j.data.num_gc_views) for j in jobs] == [(m, m) for m in range(4, 11)]
    # 16 epochs: every row contains the paper's optimal epoch (12 and 13 for M = 4, 5)
    assert all((j.trainer.max_epochs, list(j.module.lr_milestones)) == (16, [8, 12]) for j in jobs)
    jobs = sweep_jobs([*base, "+sweep=table5"])
    assert [(list(j.gc.pixel_thresh), list(j.gc.depth_thresh)) for j in jobs] == TABLE5  # pairs, not 49 jobs
    assert all(j.gc.max_penalty == 2.0 and j.gc.num_gc_views == 8 for j in jobs)
    jobs = sweep_jobs([*base, "+sweep=table6"])
    rows = [
        (
            j.model._target_.rsplit(".", 1)[1],
            j.loss._target_.rsplit(".", 1)[1],
            j.loss.get("gamma"),
            (j.model.feature, j.model.norm) == ("deformable", "gn_ws"),
            j.gc.enabled,
        )
        for j in jobs
    ]
    cas, trans = ("CasMVSNet", "DepthRegressionLoss", None), ("TransMVSNet", "CrossEntropyLoss", 2.0)
    trans_b, gcmvs = ("TransMVSNet", "CrossEntropyLoss", 0.0), ("GCMVSNet", "CrossEntropyLoss", 0.0)
    assert rows == [
        (*cas, False, False),
        (*cas, True, False),
        (*cas, False, True),
        (*trans, False, False),
        (*trans, True, False),
        (*trans, False, True),
        (*trans_b, False, False),
        (*gcmvs, True, False),
        (*trans_b, False, True),
        (*gcmvs, True, True),
    ]
    # each network's schedule: CasMVSNet's train.py and TransMVSNet's train.sh (16 epochs), GC-MVSNet's
    # rows the experiment's
    schedules = [(j.trainer.max_epochs, list(j.module.lr_milestones), j.module.weight_decay) for j in jobs]
    assert schedules == [(16, [10, 12, 14], 0.0)] * 3 + [(16, [6, 8, 12], 1e-4)] * 3 + [
        (16, [6, 8, 12], 1e-4),
        (16, [8, 12], 1e-4),
        (16, [6, 8, 12], 1e-4),
        (16, [8, 12], 1e-4),
    ]
    assert all(j.data.root is None and j.data.batch_size == 3 for j in jobs)  # the experiment still applies


def test_run_and_sweep_dirs_never_collide():
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    from gcmvs.config import register_resolvers

    register_resolvers()
    dirs = []
    for _ in range(2):  # composed in the same second (and microsecond, at worst): the random id differs
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            cfg = compose("train", return_hydra_config=True)
        with open_dict(cfg):
            cfg.hydra.runtime.cwd = "/home/user/project"
        HydraConfig.instance().set_config(cfg)
        run_dir, sweep_dir = str(cfg.hydra.run.dir), str(cfg.hydra.sweep.dir)
        dirs.append((run_dir, sweep_dir))
        # Each access resolves the interpolation again: ${now:} and ${gcmvs_uid:} are cached per config, so a
        # later access (the clock has moved on) names the same folders, and both share one stamp.
        time.sleep(0.002)
        assert str(cfg.hydra.run.dir) == run_dir and str(cfg.hydra.sweep.dir) == sweep_dir
        assert run_dir.rsplit("/", 1)[1] == sweep_dir.rsplit("/", 1)[1]
    assert dirs[0][0] != dirs[1][0] and dirs[0][1] != dirs[1][1]
    assert dirs[0][0].startswith("/home/user/project/logs/train/runs/") and dirs[0][1].startswith(
        "/home/user/project/logs/train/multiruns/"
    )


# --- bad input
def test_missing_data_root_says_what_to_set(tmp_path):
    with pytest.raises(DatasetLayoutError) as err:
        run_inprocess(["+experiment=dtu_m8", *FAST], tmp_path / "run")
    assert "data.root" in str(err.value) and "python -m gcmvs.data.synthetic --format dtu" in str(err.value)


def test_wrong_layout_names_path_and_expected(tmp_path):
    (tmp_path / "not_dtu").mkdir()
    with pytest.raises(DatasetLayoutError) as err:
        run_inprocess(["+experiment=dtu_m8", *FAST, f"data.root={tmp_path / 'not_dtu'}"], tmp_path / "run")
    assert str(tmp_path / "not_dtu") in str(err.value) and "Cameras/pair.txt" in str(err.value)


def test_malformed_cam_file_fails_at_setup(tmp_path, synthetic_roots):
    root = tmp_path / "dtu"
    shutil.copytree(synthetic_roots["dtu"], root)
    cam = root / "Cameras" / "train" / "00000003_cam.txt"
    cam.write_text(cam.read_text().replace("intrinsic", "intrinsics?"))
    with pytest.raises(MVSFormatError, match="00000003_cam.txt"):
        run_inprocess(["+experiment=dtu_m8", *FAST, f"data.root={root}", *SYNTH_SCANS], tmp_path / "run")
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_corrupt_image_in_a_worker_names_the_file(tmp_path, synthetic_roots):
    root = tmp_path / "dtu"
    shutil.copytree(synthetic_roots["dtu"], root)
    for png in (root / "Rectified").glob("scan*_train/rect_*_r5000.png"):
        png.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(MVSFormatError) as err:
        run_inprocess(
            [
                "+experiment=dtu_m8",
                *FAST,
                f"data.root={root}",
                *SYNTH_SCANS,
                "data.num_workers=1",
                "data.persistent_workers=false",
            ],
            tmp_path / "run",
        )
    message = _user_message(err.value)
    assert "rect_" in message and "r5000.png" in message and "Traceback" not in message


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("+model.foo=1", "model: unknown key(s) foo for gcmvs.models.GCMVSNet"),
        ("+bogus=1", "unknown top-level key(s) bogus"),
        ("+data.batchsize=2", "data: unknown key(s) batchsize"),
        ("+trainer.max_epoch=2", "trainer: unknown key(s) max_epoch"),
    ],
)
def test_unknown_keys_are_errors(override, expected, tmp_path, synthetic_cache):
    with pytest.raises(ConfigError, match=expected.replace("(", r"\(").replace(")", r"\)")):
        run_inprocess(["+experiment=smoke", override], tmp_path / "run", synthetic_cache)


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (
            ["data=synthetic_blendedmvs", "data.height=64", "data.width=80"],
            "data.height=64, data.width=80: the cascade network needs image sizes divisible by 32",
        ),
        (["data.width=100"], "SyntheticDTUDataModule: data.height, data.width: DTU layouts need"),
    ],
)
def test_bad_generated_sizes_fail_before_training(overrides, expected, tmp_path, synthetic_cache):
    with pytest.raises(ConfigError, match=expected):
        run_inprocess(["+experiment=smoke", *overrides], tmp_path / "run", synthetic_cache)
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_mandatory_init_ckpt_is_named(tmp_path, synthetic_roots):
    with pytest.raises(ConfigError, match="init_ckpt is required here: pass init_ckpt="):
        run_inprocess(
            ["+experiment=bld_finetune", *FAST, f"data.root={synthetic_roots['blendedmvs']}"],
            tmp_path / "run",
        )


def test_non_finite_loss_stops_with_batch_and_checkpoint(tmp_path, synthetic_cache, monkeypatch):
    from gcmvs.losses import CrossEntropyLoss

    original = CrossEntropyLoss.forward
    calls = {"n": 0}

    def poisoned(self, outputs, batch):
        loss, logs = original(self, outputs, batch)
        calls["n"] += 1
        return (loss * float("nan") if calls["n"] == 3 else loss), logs

    monkeypatch.setattr(CrossEntropyLoss, "forward", poisoned)
    run_dir = tmp_path / "run"
    with pytest.raises(NonFiniteLossError) as err:
        run_inprocess(
            ["+experiment=smoke", "callbacks.steps.every_n_train_steps=1"], run_dir, synthetic_cache
        )
    message = str(err.value)
    assert "at step 2" in message and "scan" in message and "/view " in message
    assert str(run_dir / "checkpoints" / "step00000002.ckpt") in message
    record = _metrics(run_dir)
    assert record["status"] == "failed" and "NonFiniteLossError" in record["error"]


def test_compose_run_matches_cli_outputs(tmp_path, synthetic_cache):
    cfg = compose_run(["+experiment=smoke"], tmp_path / "r", synthetic_cache)
    assert cfg.paths.output_dir == str(tmp_path / "r")
    assert cfg.callbacks.epochs.dirpath == str(tmp_path / "r" / "checkpoints")


def test_slurm_launcher_runs_one_task_per_device_and_lightning_requeues():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[
                "+experiment=dtu_m8",
                "trainer=ddp",
                "trainer.devices=4",
                "trainer.num_nodes=2",
                "hydra/launcher=submitit_slurm",
            ],
            return_hydra_config=True,
        )
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher")
    assert (launcher.tasks_per_node, launcher.gpus_per_node, launcher.nodes) == (4, 4, 2)
    assert launcher.additional_parameters.signal == "USR1@120" and launcher.max_num_timeout == 0


def test_lightning_sets_the_sampler_epoch_and_seed_zero_is_honoured(tmp_path, synthetic_cache, monkeypatch):
    import os

    from gcmvs.data.sampling import ShardedSampler

    calls = []
    original = ShardedSampler.set_epoch

    def record(self, epoch):
        if self.shuffle:
            calls.append(epoch)
        original(self, epoch)

    monkeypatch.setattr(ShardedSampler, "set_epoch", record)
    run_inprocess(
        [
            "+experiment=smoke",
            "trainer.max_epochs=3",
            "trainer.limit_train_batches=1",
            "trainer.limit_val_batches=1",
            "seed=0",
            "data.num_views_net=2",
            "gc.num_gc_views=2",
            "model.ndepths=[8,8,8]",
        ],
        tmp_path / "run",
        synthetic_cache,
    )
    assert sorted(set(calls)) == [0, 1, 2]
    assert os.environ.get("PL_GLOBAL_SEED") == "0"


@pytest.mark.slow
def test_amp_and_several_loggers_with_the_depth_figure(tmp_path, synthetic_cache):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = tmp_path / "run"
    # the light smoke (N = 2, M = 2, 8 planes, plain features): the precision and loggers are what is tested
    run_inprocess(
        [
            "+experiment=smoke",
            "trainer.precision=bf16-mixed",
            "trainer.gradient_clip_val=1.0",
            "logger=many",
            "logger.wandb.mode=disabled",
            "trainer.limit_train_batches=2",
            "trainer.limit_val_batches=1",
            "data.num_views_net=2",
            "gc.num_gc_views=2",
            "model.ndepths=[8,8,8]",
            "model.feature=plain",
        ],
        run_dir,
        synthetic_cache,
    )
    record = _metrics(run_dir)
    assert record["status"] == "finished" and math.isfinite(record["final"]["val/abs_err_mm"])
    assert (run_dir / "csv" / "metrics.csv").is_file() and (run_dir / "csv" / "hparams.yaml").is_file()
    events = EventAccumulator(str(run_dir / "tensorboard")).Reload()
    assert "val/depth" in events.Tags()["images"] and "val/abs_err_mm" in events.Tags()["scalars"]
    assert "git_commit" in (run_dir / "csv" / "hparams.yaml").read_text()


def test_wandb_is_offline_unless_asked():
    cfg = _cfg("logger=wandb")
    assert cfg.logger.wandb.mode == "offline" and cfg.logger.wandb.log_model is False


def test_ckpt_path_last_finds_the_newest_unfinished_run_of_the_same_command(tmp_path):
    import os

    from omegaconf import OmegaConf

    from gcmvs.train import prepare_run_dir

    runs = tmp_path / "logs" / "train" / "runs"

    def fake_run(name: str, overrides: list[str], status: str, mtime: float) -> Path:
        folder = runs / name
        (folder / ".hydra").mkdir(parents=True)
        OmegaConf.save(OmegaConf.create(overrides), folder / ".hydra" / "overrides.yaml")
        (folder / "metrics.json").write_text(json.dumps({"status": status}))
        ckpt = folder / "checkpoints" / "last.ckpt"
        ckpt.parent.mkdir()
        ckpt.write_bytes(b"x")
        os.utime(ckpt, (mtime, mtime))
        return ckpt

    mine = ["+experiment=smoke", "gc.max_penalty=3"]
    fake_run("a", mine, "running", 1000)
    newest = fake_run("b", [*mine, "ckpt_path=last", "hydra.run.dir=x"], "running", 2000)
    fake_run("c", mine, "finished", 3000)  # finished: never resumed
    fake_run("d", ["+experiment=smoke", "gc.max_penalty=2"], "running", 4000)  # another command
    cfg = compose_run([*mine, "ckpt_path=last", f"paths.log_dir={tmp_path / 'logs'}"], tmp_path / "new")
    assert prepare_run_dir(cfg, tmp_path / "new", rank_zero=True) == str(newest)
    cfg = compose_run(
        ["+experiment=smoke", "gc.max_penalty=2.5", "ckpt_path=last", f"paths.log_dir={tmp_path / 'logs'}"],
        tmp_path / "other",
    )
    with pytest.raises(ConfigError, match="no unfinished run of this command"):
        prepare_run_dir(cfg, tmp_path / "other", rank_zero=True)


def test_a_run_folder_is_not_reused_with_another_config(tmp_path):
    from gcmvs.train import prepare_run_dir

    run_dir = tmp_path / "run"
    assert prepare_run_dir(compose_run(["+experiment=smoke"], run_dir), run_dir, rank_zero=True) is None
    with pytest.raises(ConfigError, match="different config"):
        prepare_run_dir(compose_run(["+experiment=smoke", "module.lr=0.1"], run_dir), run_dir, rank_zero=True)
