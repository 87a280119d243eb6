"""The paper's tables as data: ``experiments/paper_tables.yaml`` read and checked, and the jobs of a sweep.

A table is a list of rows in the paper's order: job rows (made by their ``override`` strings; the ``i``-th job
row is job ``i`` of the table's Hydra multirun, folder ``i``) and the peers' rows the paper prints
(``paper_only``: its numbers, no job). :func:`sweep_overrides` expands a ``conf/sweep/*.yaml`` file the way
Hydra's basic sweeper does, so the two can be compared (tests, and ``collect`` for each job folder).
"""

from __future__ import annotations

import itertools
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

from gcmvs.config import CONF_DIR, PAPER_TABLES

__all__ = [
    "BENCHMARKS",
    "PAPER_TABLES",
    "Metric",
    "Row",
    "Table",
    "TableError",
    "load_tables",
    "needed_overrides",
    "sweep_overrides",
]

BENCHMARKS = ("dtu", "blendedmvs", "tnt")
_REQUIRED = re.compile(r"\$\{required:([\w.]+),([^}]*)\}")  # conf: ${required:KEY,WHAT}


class TableError(ValueError):
    """``paper_tables.yaml`` (or a sweep file) is not what the experiments need; the message says where."""


@dataclass(frozen=True)
class Metric:
    name: str
    label: str
    unit: str
    better: str  # "lower" | "higher"


@dataclass(frozen=True)
class Row:
    name: str
    override: tuple[str, ...]
    paper: dict[str, float | None]
    note: str | None = None
    paper_only: bool = False  # a peer's row as the paper prints it: no job


@dataclass(frozen=True)
class Table:
    name: str
    title: str
    numbering: str
    benchmark: str
    experiment: str | None
    sweep: str | None
    protocol: str
    tiny_size: str
    tiny_protocol: str
    metrics: dict[str, Metric]
    rows: tuple[Row, ...]
    notes: tuple[str, ...] = field(default=())
    tiny_overrides: tuple[str, ...] = field(default=())
    checkpoint: tuple[str, ...] = field(default=())  # test-time tables: the training of the tested checkpoint

    @property
    def jobs(self) -> tuple[Row, ...]:
        """The rows that are jobs, in job order."""
        return tuple(r for r in self.rows if not r.paper_only)


def _need(node: dict, key: str, where: str, kind: type | tuple[type, ...]):
    if key not in node:
        raise TableError(f"{where}: missing key {key!r}")
    value = node[key]
    if not isinstance(value, kind):
        raise TableError(f"{where}.{key}: expected {getattr(kind, '__name__', kind)}, got {value!r}")
    return value


def _metric(name: str, node, where: str) -> Metric:
    if not isinstance(node, dict):
        raise TableError(f"{where}: expected a mapping with label, unit and better")
    better = _need(node, "better", where, str)
    if better not in ("lower", "higher"):
        raise TableError(f"{where}.better: expected lower or higher, got {better!r}")
    return Metric(name, _need(node, "label", where, str), _need(node, "unit", where, str), better)


def _strings(node: dict, key: str, where: str) -> tuple[str, ...]:
    values = _need(node, key, where, list)
    if not all(isinstance(o, str) for o in values):
        raise TableError(f"{where}.{key}: expected a list of override strings, got {values!r}")
    return tuple(values)


def _row(node, metrics: dict[str, Metric], where: str) -> Row:
    if not isinstance(node, dict):
        raise TableError(f"{where}: expected a mapping with name, override (or paper_only: true) and paper")
    paper_only = node.get("paper_only", False)
    if not isinstance(paper_only, bool) or paper_only == ("override" in node):
        raise TableError(f"{where}: expected either override (a job) or paper_only: true (a peer's row)")
    override = () if paper_only else _strings(node, "override", where)
    paper = _need(node, "paper", where, dict)
    if set(paper) != set(metrics):
        raise TableError(
            f"{where}.paper: keys {sorted(paper)} differ from the table's metrics {sorted(metrics)}"
        )
    for key, value in paper.items():
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
            raise TableError(f"{where}.paper.{key}: expected a number or null, got {value!r}")
    return Row(
        _need(node, "name", where, str),
        override,
        {k: None if v is None else float(v) for k, v in paper.items()},
        node.get("note"),
        paper_only,
    )


def _table(name: str, node, where: str) -> Table:
    if not isinstance(node, dict):
        raise TableError(f"{where}: expected a mapping")
    benchmark = _need(node, "benchmark", where, str)
    if benchmark not in BENCHMARKS:
        raise TableError(f"{where}.benchmark: expected one of {', '.join(BENCHMARKS)}, got {benchmark!r}")
    metrics_node = _need(node, "metrics", where, dict)
    metrics = {k: _metric(k, v, f"{where}.metrics.{k}") for k, v in metrics_node.items()}
    rows = _need(node, "rows", where, list)
    if not rows:
        raise TableError(f"{where}.rows: empty")
    parsed = tuple(_row(r, metrics, f"{where}.rows[{i}]") for i, r in enumerate(rows))
    if all(r.paper_only for r in parsed):
        raise TableError(f"{where}.rows: no job row (every row is paper_only)")
    tiny = _need(node, "tiny", where, dict)
    experiment, sweep = node.get("experiment"), node.get("sweep")
    for key, value, group in (
        ("experiment", experiment, "experiment"),
        ("sweep", sweep, "sweep"),
        ("protocol", node.get("protocol"), "protocol"),
        ("tiny.size", tiny.get("size"), "size"),
        ("tiny.protocol", tiny.get("protocol"), "protocol"),
    ):
        if value is not None and not (CONF_DIR / group / f"{value}.yaml").is_file():
            raise TableError(f"{where}.{key}: no config conf/{group}/{value}.yaml")
    return Table(
        name,
        _need(node, "title", where, str),
        _need(node, "numbering", where, str),
        benchmark,
        experiment,
        sweep,
        _need(node, "protocol", where, str),
        _need(tiny, "size", f"{where}.tiny", str),
        _need(tiny, "protocol", f"{where}.tiny", str),
        metrics,
        parsed,
        tuple(node.get("notes") or ()),
        _strings(tiny, "overrides", f"{where}.tiny") if "overrides" in tiny else (),
        _strings(node, "checkpoint", where) if node.get("checkpoint") is not None else (),
    )


def load_tables(path: str | os.PathLike = PAPER_TABLES) -> dict[str, Table]:
    """Every table of ``path`` (default: the repository's ``experiments/paper_tables.yaml``, or a wheel's
    copy), checked.

    Raises:
        TableError: naming the file and the key that is wrong.
    """
    path = Path(path)
    try:
        data = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    except (OSError, ValueError) as err:
        raise TableError(f"{path}: cannot read it ({err})") from None
    tables = data.get("tables") if isinstance(data, dict) else None
    if not isinstance(tables, dict) or not tables:
        raise TableError(f"{path}: expected a top-level 'tables' mapping")
    try:
        return {name: _table(name, node, f"tables.{name}") for name, node in tables.items()}
    except TableError as err:
        raise TableError(f"{path}: {err}") from None


def sweep_overrides(sweep: str | None) -> list[tuple[str, ...]]:
    """The overrides of each job of ``conf/sweep/{sweep}.yaml`` in Hydra's job order (``[()]`` for None).

    Hydra's basic sweeper takes the cartesian product of ``hydra.sweeper.params`` in their order, each
    expanded by the override parser (``range(4,11)``, comma lists, dict values)."""
    if sweep is None:
        return [()]
    from hydra.core.override_parser.overrides_parser import OverridesParser

    path = CONF_DIR / "sweep" / f"{sweep}.yaml"
    params = OmegaConf.select(OmegaConf.load(path), "hydra.sweeper.params")
    if not params:
        raise TableError(f"{path}: no hydra.sweeper.params")
    parser = OverridesParser.create()
    axes = []
    for key, value in params.items():
        override = parser.parse_override(f"{key}={value}")
        values = list(override.sweep_string_iterator()) if override.is_sweep_override() else [str(value)]
        axes.append([f"{key}={v}" for v in values])
    return [tuple(job) for job in itertools.product(*axes)]


def _required(path: Path) -> dict[str, str]:
    """``KEY -> WHAT`` of every ``${required:KEY,WHAT}`` of a config file."""
    return {key: what.strip() for key, what in _REQUIRED.findall(path.read_text())}


def _defaults(path: Path) -> list:
    return OmegaConf.to_container(OmegaConf.load(path)).get("defaults") or []


def _experiment_files(name: str) -> list[Path]:
    """``conf/experiment/NAME.yaml`` after the experiments its defaults list names (``- dtu_m8``)."""
    path = CONF_DIR / "experiment" / f"{name}.yaml"
    parents = [d for d in _defaults(path) if isinstance(d, str) and d != "_self_"]
    return [*(p for parent in parents for p in _experiment_files(parent)), path]


def needed_overrides(table: Table) -> dict[str, str]:
    """What a real (not ``--tiny``) run of ``table`` must be given on the command line: ``KEY -> WHAT``.

    A training table: its experiment's data root (``root: null`` in ``conf/data/``) and its ``${required:}``
    keys, unless ``protocol.ckpt_path`` is given (then nothing is trained); a test-time table:
    ``protocol.ckpt_path``; both: the ``${required:}`` keys of the table's ``conf/protocol/`` file."""
    needed = {}
    if table.experiment is None:
        trained = f" (trained with {' '.join(table.checkpoint)})" if table.checkpoint else ""
        needed["protocol.ckpt_path"] = f"the checkpoint to test{trained}"
    else:
        data = None
        for path in _experiment_files(table.experiment):
            data = next(
                (
                    d["override /data"]
                    for d in _defaults(path)
                    if isinstance(d, dict) and "override /data" in d
                ),
                data,
            )
            needed.update(_required(path))
        if data is not None and OmegaConf.load(CONF_DIR / "data" / f"{data}.yaml").get("root", "") is None:
            needed = {"data.root": f"the training set of conf/data/{data}.yaml", **needed}
    return {**needed, **_required(CONF_DIR / "protocol" / f"{table.protocol}.yaml")}
