"""What the notebooks in ``notebooks/`` share: where their inputs are, and the files they read, checked.

Each notebook names its input folder in its first cell: an environment variable if set, else where the
command that writes it puts it (relative to the project root, so the notebook runs from the root or from
``notebooks/``). The readers check the contract formats (header, enumerations, numbers) and name the file
and line of anything wrong.
"""

from __future__ import annotations

import csv
import os
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

# the formats are their writers': `gcmvs.experiments collect` (one line per (row, metric)) and
# `gcmvs.experiments.studies` (validation metrics over training steps, per variant and seed)
from gcmvs.experiments.collect import CSV_HEADER as TABLE_HEADER
from gcmvs.experiments.studies import CURVES_HEADER, seed_band
from gcmvs.runs import RUN_RECORD

__all__ = [
    "CURVES_HEADER",
    "TABLE_HEADER",
    "input_path",
    "newest_run",
    "project_root",
    "read_curves",
    "read_table",
    "run_config",
    "seed_bands",
]

_CHOICES = {
    "status": ("ok", "failed", "missing", "incomplete"),
    "better": ("lower", "higher"),
    "synthetic": ("true", "false"),
}


def project_root(start: Path | None = None) -> Path:
    """The nearest folder at or above ``start`` (default: the working directory) holding ``pyproject.toml``;
    ``start`` itself when there is none."""
    start = (start or Path.cwd()).resolve()
    return next((p for p in (start, *start.parents) if (p / "pyproject.toml").is_file()), start)


def input_path(env: str, default: str | Path, what: str, hint: str) -> Path:
    """The folder (or file) named by the environment variable ``env``, else ``default`` (project root).

    Raises:
        FileNotFoundError: it does not exist; the message says which variable to set or what to run.
    """
    value = os.environ.get(env)
    path = Path(value).expanduser() if value else project_root() / default
    if not path.exists():
        origin = f"from ${env}" if value else f"the default; set ${env} to read another"
        raise FileNotFoundError(f"{what}: {path} does not exist ({origin}). Run `{hint}` first.")
    return path


def newest_run(runs: Path) -> Path:
    """The newest run folder under ``runs`` (``make demo``'s ``outputs/demo/runs/<time>``: names sort by time)
    that holds a ``metrics.json``; ``runs`` itself when it is a run folder."""
    if (runs / RUN_RECORD).is_file():
        return runs
    found = sorted(p for p in runs.iterdir() if (p / RUN_RECORD).is_file()) if runs.is_dir() else []
    if not found:
        raise FileNotFoundError(f"{runs}: no run folder (with metrics.json) in it. Run `make demo` first.")
    return found[-1]


def _rows(path: Path, header: Sequence[str]) -> list[tuple[int, dict[str, str]]]:
    """``(line number, row)`` of a CSV whose header must be exactly ``header``."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    with open(path, newline="") as f:
        reader = csv.reader(f)
        found = next(reader, None)
        if found is None or tuple(found) != tuple(header):
            got = ",".join(found or []) or "none"
            raise ValueError(f"{path}: header must be {','.join(header)}, got {got}")
        rows = []
        for row in reader:
            if len(row) != len(header):
                raise ValueError(f"{path}, line {reader.line_num}: {len(row)} fields, expected {len(header)}")
            rows.append((reader.line_num, dict(zip(header, row, strict=True))))
    if not rows:
        raise ValueError(f"{path}: no data lines under the header")
    return rows


def _number(text: str, path: Path, line: int, column: str, allow_empty: bool) -> float | None:
    if text == "" and allow_empty:
        return None
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{path}, line {line}: {column} must be a number, got {text!r}") from None


def read_table(path: str | os.PathLike) -> list[dict]:
    """One collected ablation table (:data:`TABLE_HEADER`).

    Returns:
        one dict per line: the text columns as written, ``value`` / ``paper`` as float or None (empty),
        ``synthetic`` as bool.
    """
    path = Path(path)
    out = []
    for line, row in _rows(path, TABLE_HEADER):
        for column, choices in _CHOICES.items():
            if row[column] not in choices:
                raise ValueError(
                    f"{path}, line {line}: {column} must be one of {', '.join(choices)}, got {row[column]!r}"
                )
        row["value"] = _number(row["value"], path, line, "value", allow_empty=True)
        row["paper"] = _number(row["paper"], path, line, "paper", allow_empty=True)
        row["synthetic"] = row["synthetic"] == "true"
        out.append(row)
    return out


def read_curves(path: str | os.PathLike) -> list[dict]:
    """A study's ``curves.csv`` (:data:`CURVES_HEADER`): ``seed`` and ``step`` as int, ``value`` as float."""
    path = Path(path)
    out = []
    for line, row in _rows(path, CURVES_HEADER):
        for column in ("seed", "step"):
            try:
                row[column] = int(row[column])
            except ValueError:
                raise ValueError(
                    f"{path}, line {line}: {column} must be an integer, got {row[column]!r}"
                ) from None
        row["value"] = _number(row["value"], path, line, "value", allow_empty=False)
        out.append(row)
    return out


def seed_bands(rows: Sequence[dict]) -> dict[tuple[str, str], dict[str, np.ndarray]]:
    """Mean and spread over seeds of each (variant, metric) curve.

    Args:
        rows: :func:`read_curves` rows of one study; a repeated (variant, seed, step, metric) keeps the last
            (a resumed run logs a step again).

    Returns:
        ``{(variant, metric): {"step", "mean", "std", "low", "high", "n"}}``: the study's own band
        (:func:`gcmvs.experiments.studies.seed_band`: mean, sample standard deviation, min, max and count of
        the finite values at each step logged by any seed).
    """
    curves: dict[tuple[str, str], dict[int, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
    for r in rows:
        curves[(r["variant"], r["metric"])][r["seed"]][r["step"]] = r["value"]
    return {key: seed_band([sorted(c.items()) for c in by_seed.values()]) for key, by_seed in curves.items()}


def run_config(run_dir: str | os.PathLike):
    """The config a ``gcmvs.train`` run folder was trained with (``run_config.yaml``), its paths resolved.

    ``paths.root_dir`` is the working directory the run was started in (``.hydra/hydra.yaml``; the current
    one without it) and ``paths.output_dir`` the folder itself, so ``data`` and ``gc`` can be instantiated
    outside Hydra.
    """
    from omegaconf import OmegaConf

    from gcmvs.config import register_resolvers

    run_dir = Path(run_dir)
    path = run_dir / "run_config.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir}: no run_config.yaml, not a gcmvs.train run folder")
    cfg = OmegaConf.load(path)
    hydra_file = run_dir / ".hydra" / "hydra.yaml"
    cwd = OmegaConf.load(hydra_file).hydra.runtime.cwd if hydra_file.is_file() else str(Path.cwd())
    register_resolvers()
    cfg.paths.root_dir, cfg.paths.output_dir = str(cwd), str(run_dir.resolve())
    return cfg
