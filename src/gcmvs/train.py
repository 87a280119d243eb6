"""``python -m gcmvs.train [+experiment=NAME] [overrides]``: the training entry point (Hydra + Lightning).

One run = one folder (``hydra.run.dir``; in a sweep, ``hydra.sweep.dir/N``) holding everything it writes:
``checkpoints/``, ``metrics.json`` (status, final and best metrics), the CSV log, ``images/``,
``run_config.yaml`` and the Hydra ``.hydra/`` record — the layout and the status of :mod:`gcmvs.runs`.

Resuming: rerunning a command in the same run folder continues from its newest checkpoint (this is what a
SLURM requeue does); ``ckpt_path=last`` continues the newest unfinished run of the same command (same
overrides) in a new folder; ``ckpt_path=PATH`` continues from that Lightning checkpoint. ``init_ckpt=PATH``
only loads network weights (a gcmvs, converted or reference checkpoint) for a fine-tune. A finished run is
never overwritten, and a run folder is never reused with a different config. An interrupted ``-m`` sweep
resumes with the same command and ``hydra.sweep.dir``: finished jobs are skipped, the others resume in their
folders. With wandb, a run folder keeps its wandb run id (``wandb_id.txt``), so a resumed run logs on into it.
"""

from __future__ import annotations

import logging
import secrets
import subprocess
import sys
import traceback
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from gcmvs import runs
from gcmvs.atomic import atomic_write
from gcmvs.config import CONF_DIR, ConfigError, check_config, register_resolvers

log = logging.getLogger("gcmvs.train")
ROOT_KEYS = {
    "data",
    "model",
    "loss",
    "gc",
    "module",
    "callbacks",
    "logger",
    "trainer",
    "paths",
    "task_name",
    "seed",
    "ckpt_path",
    "init_ckpt",
    "train",
    "monitor",
    "monitor_mode",
    "tags",
}

register_resolvers()


# --- run folders and resuming (the folder contract: gcmvs.runs)
def _runs_root(cfg: DictConfig) -> Path:
    """Where ``ckpt_path=last`` looks for runs of the same command."""
    return Path(cfg.paths.log_dir) / cfg.task_name / "runs"


def _config_text(cfg: DictConfig) -> str:
    """The config as the run folder records it (``run_config.yaml``), less the resume choice."""
    return OmegaConf.to_yaml(OmegaConf.masked_copy(cfg, [k for k in cfg if k != "ckpt_path"]))


def _check_same_config(cfg: DictConfig, run_dir: Path) -> None:
    snapshot = run_dir / runs.CONFIG_SNAPSHOT
    if snapshot.is_file() and snapshot.read_text() != _config_text(cfg):
        raise ConfigError(
            f"{run_dir} holds a run with a different config ({snapshot}); not mixing them: "
            f"choose another hydra.run.dir, or rerun with the same settings to resume"
        )


def finished_sweep_job(cfg: DictConfig, run_dir: Path) -> dict | None:
    """The record of a sweep job that an earlier launch of the same sweep finished, else None.

    Rerunning an interrupted ``-m`` sweep with the same ``hydra.sweep.dir`` skips such jobs (their folder is
    left as it is) and resumes the others; outside a sweep a finished folder is refused instead.
    """
    status = runs.run_record(run_dir)
    if HydraConfig.get().mode != RunMode.MULTIRUN or not cfg.train or status.get("status") != runs.FINISHED:
        return None
    _check_same_config(cfg, run_dir)
    return status


def prepare_run_dir(cfg: DictConfig, run_dir: Path, rank_zero: bool) -> str | None:
    """Refuse to overwrite a finished run or to reuse a folder with another config; pick what to resume from.

    Returns:
        the Lightning checkpoint to resume from, or None to start fresh.
    """
    status = runs.run_record(run_dir)
    if rank_zero and cfg.train:
        if status.get("status") == runs.FINISHED:
            raise ConfigError(
                f"{run_dir} holds a finished run (step {status.get('step')}); not overwriting "
                f"it: choose another hydra.run.dir, or delete that folder to train again"
            )
        _check_same_config(cfg, run_dir)
        atomic_write(run_dir / runs.CONFIG_SNAPSHOT, _config_text(cfg).encode())
    if cfg.ckpt_path is None:
        ckpt = runs.newest_checkpoint(run_dir) if cfg.train else None  # validate-only: weights as configured
    elif cfg.ckpt_path == "last":
        ckpt = runs.newest_checkpoint(run_dir) or runs.resumable_checkpoint(
            _runs_root(cfg), HydraConfig.get().overrides.task, exclude=run_dir
        )
        if ckpt is None:
            raise ConfigError(
                "ckpt_path=last: no unfinished run of this command (same overrides) with a "
                f"checkpoint under {_runs_root(cfg)}"
            )
    else:
        ckpt = Path(cfg.ckpt_path)
        if not ckpt.is_file():
            raise ConfigError(f"ckpt_path={cfg.ckpt_path}: no such checkpoint file")
    if ckpt is not None:
        log.info("resuming from %s", ckpt)
    return str(ckpt) if ckpt else None


def wandb_run_id(run_dir: Path, rank_zero: bool) -> str | None:
    """The wandb run id of ``run_dir``, made and stored there (``wandb_id.txt``) on first use.

    A run resumed in its folder (a SLURM requeue, the same command again) logs into the same wandb run; every
    sweep job has its own folder, so its own run. Other ranks only read it (they log nothing to wandb).
    """
    path = run_dir / runs.WANDB_ID
    if path.is_file():
        return path.read_text().strip()
    if not rank_zero:
        return None
    run_id = secrets.token_hex(4)  # wandb ids: letters and digits
    atomic_write(path, f"{run_id}\n".encode())
    return run_id


def _logger_run_id(node: DictConfig, run_dir: Path, rank_zero: bool) -> dict:
    """``id`` of a WandbLogger whose ``id`` is not set (``conf/logger/wandb.yaml``): :func:`wandb_run_id`."""
    if not str(node.get("_target_", "")).endswith("WandbLogger") or node.get("id") is not None:
        return {}
    return {"id": wandb_run_id(run_dir, rank_zero)}


# --- checks
def _refuse_ddp_in_multirun(cfg: DictConfig) -> None:
    """A DDP strategy that spawns its own processes re-runs ``sys.argv``: inside ``-m`` every child would run
    the whole sweep. External launchers (SLURM tasks, torchrun) spawn nothing and are fine."""
    from lightning.fabric.plugins.environments import SLURMEnvironment, TorchElasticEnvironment

    strategy = str(cfg.trainer.get("strategy", "auto"))
    devices = cfg.trainer.get("devices", 1)
    single = devices in (1, "1", [0]) and cfg.trainer.get("num_nodes", 1) == 1
    if HydraConfig.get().mode != RunMode.MULTIRUN or "ddp" not in strategy or single:
        return
    if SLURMEnvironment.detect() or TorchElasticEnvironment.detect():
        return
    raise ConfigError(
        f"trainer.strategy={strategy} cannot run inside a -m sweep on this machine: Lightning "
        "would relaunch the command line and every process would run the whole sweep. Sweep "
        "with one device per job (trainer=gpu), or send the sweep to SLURM "
        "(hydra/launcher=submitit_slurm, which starts one task per device), or train DDP as a "
        "single run (no -m)"
    )


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", CONF_DIR, "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", CONF_DIR, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        return out + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def parameter_counts(model) -> dict[str, int]:
    counts = {
        "total": sum(p.numel() for p in model.parameters()),
        "trainable": sum(p.numel() for p in model.parameters() if p.requires_grad),
    }
    counts.update(
        {name: sum(p.numel() for p in child.parameters()) for name, child in model.named_children()}
    )
    return counts


def _quiet_lightning_logging() -> None:
    """Lightning adds its own console handler at import: under Hydra's logging every line would print twice.
    Keep Hydra's (console + the run's log file) and drop Lightning's advertising tip."""
    import lightning  # noqa: F401  (the handler is attached at import)

    top = logging.getLogger("lightning")
    for handler in list(top.handlers):
        top.removeHandler(handler)
    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).propagate = True
    logging.getLogger("lightning.pytorch.utilities.rank_zero").addFilter(
        lambda record: "litlogger" not in record.getMessage()
    )


def _build(node, **kwargs):
    """``hydra.utils.instantiate``, but a constructor's own error reaches the user as it was raised (Hydra
    wraps it in an InstantiationException whose message repeats the target and the repr)."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    try:
        return instantiate(node, **kwargs)
    except InstantiationException as err:
        cause = err.__cause__
        if cause is None:
            raise
        if isinstance(cause, ValueError) and not isinstance(cause, _user_errors()):
            # a constructor's argument check is a config error: one line for the user, not a traceback
            raise ConfigError(f"{node.get('_target_', 'config')}: {cause}") from None
        raise cause from None


def _check_image_size(datamodule) -> None:
    """Generated data has a configurable size; the cascade needs multiples of 32 (say so before training)."""
    height, width = getattr(datamodule, "height", None), getattr(datamodule, "width", None)
    if height is not None and width is not None and (height % 32 or width % 32):
        raise ConfigError(
            f"data.height={height}, data.width={width}: the cascade network needs image sizes divisible by 32"
        )


# --- the run
def run(cfg: DictConfig) -> float | None:
    """Train (or, with ``train=false``, validate) as configured; returns the best monitored value."""
    import lightning as L
    from lightning.fabric.utilities.rank_zero import rank_zero_only

    from gcmvs.lit.callbacks import RunRecord
    from gcmvs.lit.checkpoint import AtomicCheckpointIO
    from gcmvs.models.checkpoint import load_weights

    _quiet_lightning_logging()
    check_config(cfg, ROOT_KEYS)
    _refuse_ddp_in_multirun(cfg)
    run_dir = Path(cfg.paths.output_dir)
    done = finished_sweep_job(cfg, run_dir)
    if done is not None:
        log.info(
            "%s: finished by an earlier launch of this sweep (step %s); skipped", run_dir, done.get("step")
        )
        return (done.get("best") or {}).get("value")
    ckpt_path = prepare_run_dir(cfg, run_dir, rank_zero_only.rank == 0)
    if cfg.seed is not None:
        L.seed_everything(cfg.seed, workers=True)

    data_cfg = cfg.data
    if OmegaConf.is_missing(data_cfg, "root"):
        data_cfg = OmegaConf.merge(data_cfg, {"root": None})  # the DataModule explains what data.root needs
    datamodule = _build(data_cfg)
    _check_image_size(datamodule)
    model = _build(cfg.model)
    if cfg.init_ckpt:
        load_weights(model, cfg.init_ckpt)
        log.info("network weights from %s", cfg.init_ckpt)
    module = _build(cfg.module, model=model, loss=_build(cfg.loss))

    info = {
        "overrides": list(HydraConfig.get().overrides.task),
        "git_commit": _git_commit(),
        "parameters": parameter_counts(model),
        "run_dir": str(run_dir),
        "experiment": HydraConfig.get().runtime.choices.get("experiment"),
    }
    callbacks = [_build(c) for c in (cfg.callbacks or {}).values() if c is not None]
    callbacks.append(RunRecord(run_dir / runs.RUN_RECORD, cfg.monitor, cfg.monitor_mode, info))
    loggers = [
        _build(c, **_logger_run_id(c, run_dir, rank_zero_only.rank == 0))
        for c in (cfg.logger or {}).values()
        if c is not None
    ]
    trainer = _build(
        cfg.trainer, callbacks=callbacks, logger=loggers or False, plugins=[AtomicCheckpointIO()]
    )
    for logger in trainer.loggers:
        logger.log_hyperparams({"config": OmegaConf.to_container(cfg, resolve=True), **info})
    log.info(
        "%s: %s parameters; outputs in %s", type(model).__name__, f"{info['parameters']['total']:,}", run_dir
    )

    if cfg.train:
        trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path)
    else:
        trainer.validate(module, datamodule=datamodule, ckpt_path=ckpt_path)
    record = next(c for c in callbacks if isinstance(c, RunRecord))
    if trainer.is_global_zero:
        shown = ", ".join(
            f"{k.removeprefix('val/')} {v:.4g}"
            for k, v in record.final.items()
            if k.startswith("val/") and v is not None
        )
        log.info("final validation: %s", shown)
        log.info("run folder: %s", run_dir)
    return record.best["value"] if record.best else None


def _user_message(err: BaseException) -> str:
    text = str(err).strip()
    if "Original Traceback" in text:  # re-raised from a DataLoader worker: its last line is the error
        text = text.splitlines()[-1].split(": ", 1)[-1]
    return text


def _user_errors() -> tuple[type[BaseException], ...]:
    from gcmvs.data.errors import DatasetLayoutError, MVSFormatError
    from gcmvs.lit.module import NonFiniteLossError

    return (
        ConfigError,
        DatasetLayoutError,
        MVSFormatError,
        NonFiniteLossError,
        FileNotFoundError,
        FileExistsError,
    )


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="train")
def main(cfg: DictConfig) -> float | None:
    try:
        return run(cfg)
    except _user_errors() as err:
        message = _user_message(err)
        out = Path(cfg.paths.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "error.log").write_text("".join(traceback.format_exception(err)))
        print(f"gcmvs.train: error: {message}\n  (traceback in {out / 'error.log'})", file=sys.stderr)
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            raise RuntimeError(message) from None  # the sweep records this job as failed and goes on
        raise SystemExit(1) from None
    finally:
        _finish_wandb()


def _finish_wandb() -> None:
    """One wandb run per job: a sweep job must not reuse the previous job's run."""
    wandb = sys.modules.get("wandb")
    if wandb is not None and getattr(wandb, "run", None) is not None:
        wandb.finish()


if __name__ == "__main__":
    main()
