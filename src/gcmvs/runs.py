"""The run-folder contract: what a ``gcmvs.train`` run folder holds, its status, and which run to resume.

One run = one folder (``hydra.run.dir``; in a sweep, ``hydra.sweep.dir/N``)::

    metrics.json        the run record (RunRecord callback): status, monitor, best, final metrics, step, epoch
    run_config.yaml     the config it was started with (a folder is never reused with another one)
    checkpoints/        last.ckpt, epochNNN.ckpt, stepNNNNNNNN.ckpt, best.ckpt (per conf/callbacks/)
    csv/metrics.csv     the CSV log (every logged value per step)
    images/             the depth figures
    wandb_id.txt        the wandb run id, when wandb logs (a resumed run logs on into it)
    .hydra/             Hydra's record of the command (overrides.yaml: what "the same command" compares)

``metrics.json`` status: ``running`` | ``validated`` (``train=false``) | ``finished`` | ``failed`` |
``interrupted``; only ``finished`` is final, every other run resumes from its newest checkpoint. Every reader
of a run's status goes through :func:`run_status` / :func:`run_record`. No Lightning, no Hydra: the
experiments, studies, demo and notebooks read run folders without the training stack.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

__all__ = [
    "BEST_CHECKPOINT",
    "CHECKPOINTS",
    "CONFIG_SNAPSHOT",
    "CSV_LOG",
    "FINISHED",
    "HYDRA_OVERRIDES",
    "IMAGES",
    "RUN_RECORD",
    "WANDB_ID",
    "RecordError",
    "comparable_overrides",
    "is_finished",
    "newest_checkpoint",
    "read_record",
    "resumable_checkpoint",
    "run_record",
    "run_status",
]

RUN_RECORD = "metrics.json"
CONFIG_SNAPSHOT = "run_config.yaml"
CHECKPOINTS = "checkpoints"
BEST_CHECKPOINT = f"{CHECKPOINTS}/best.ckpt"
CSV_LOG = "csv/metrics.csv"
IMAGES = "images"
WANDB_ID = "wandb_id.txt"
HYDRA_OVERRIDES = ".hydra/overrides.yaml"
FINISHED = "finished"

PathLike = str | os.PathLike


class RecordError(ValueError):
    """A JSON record exists but cannot be read; the message names the file."""


def read_record(path: PathLike, strict: bool = False) -> dict:
    """The JSON object in ``path`` (a ``metrics.json``, an experiments ``eval.json``), ``{}`` when the file
    is missing.

    Args:
        strict: raise :class:`RecordError` for a file that is unreadable or not a JSON object; otherwise
            ``{}`` (a record that cannot be read says nothing: the run counts as unfinished).
    """
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as err:
        if strict:
            raise RecordError(f"{path}: unreadable ({err})") from None
        return {}
    if not isinstance(record, dict):
        if strict:
            raise RecordError(f"{path}: unreadable (a JSON {type(record).__name__}, not an object)")
        return {}
    return record


def run_record(run_dir: PathLike) -> dict:
    """The run's ``metrics.json`` (:func:`read_record`, lenient)."""
    return read_record(Path(run_dir) / RUN_RECORD)


def run_status(run_dir: PathLike) -> str | None:
    """The run's status (module docstring); None without a readable ``metrics.json``."""
    return run_record(run_dir).get("status")


def is_finished(run_dir: PathLike) -> bool:
    """Whether the run folder holds a finished training (never overwritten, never resumed)."""
    return run_status(run_dir) == FINISHED


def newest_checkpoint(run_dir: PathLike) -> Path | None:
    """The checkpoint written last in the run folder: ``checkpoints/*.ckpt`` or a SLURM ``hpc_ckpt_*.ckpt``
    (a kill between two saves can leave ``last.ckpt`` older than the step checkpoint)."""
    run_dir = Path(run_dir)
    found = [
        p for p in [*(run_dir / CHECKPOINTS).glob("*.ckpt"), *run_dir.glob("hpc_ckpt_*.ckpt")] if p.is_file()
    ]
    return max(found, key=lambda p: p.stat().st_mtime) if found else None


def comparable_overrides(overrides: Iterable[str]) -> list[str]:
    """What makes two commands "the same": their overrides less the resume choice and where things go."""
    skip = ("ckpt_path=", "hydra.", "hydra/", "paths.")
    return sorted(o for o in overrides if not o.lstrip("+~").startswith(skip))


def resumable_checkpoint(
    runs: PathLike, overrides: Iterable[str], exclude: PathLike | None = None
) -> Path | None:
    """The newest checkpoint of an unfinished run under ``runs`` made by the same command (the same
    :func:`comparable_overrides` in its ``.hydra/overrides.yaml``), ``exclude`` (the current folder) left
    out; None when there is none.

    Args:
        runs: the folder holding the run folders (``{log_dir}/{task_name}/runs``).
        overrides: this command's overrides.
        exclude: a run folder not to consider.
    """
    from omegaconf import OmegaConf

    mine = comparable_overrides(overrides)
    skip = None if exclude is None else Path(exclude).resolve()
    best = None
    for folder in Path(runs).glob("*"):
        if folder.resolve() == skip or is_finished(folder):
            continue
        try:
            theirs = comparable_overrides(OmegaConf.load(folder / HYDRA_OVERRIDES))
        except OSError:
            continue
        ckpt = newest_checkpoint(folder)
        if theirs == mine and ckpt and (best is None or ckpt.stat().st_mtime > best.stat().st_mtime):
            best = ckpt
    return best
