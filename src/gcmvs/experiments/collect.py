"""Gather the jobs of a table's multirun folder into a long CSV and a markdown table beside the paper's rows.

Job row ``i`` of the table is job folder ``MULTIRUN_DIR/i``; the peers' rows (``paper_only``) are written with
status ``paper``, their printed numbers and no value of ours, where the paper prints them. A job is ``ok``
when its ``eval.json`` says so, ``failed`` when its ``eval.json`` or ``metrics.json`` says so (or it left an
``error.log``), ``incomplete`` when the folder exists without either (still running, or killed), ``missing``
when there is no folder. Every row is written whatever its status: nothing is dropped, and a half-finished
sweep collects what is there.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

from gcmvs.atomic import atomic_write
from gcmvs.experiments.tables import Row, Table, TableError
from gcmvs.runs import RUN_RECORD, RecordError, read_record

__all__ = [
    "CSV_HEADER",
    "EVAL_RECORD",
    "PLAN",
    "JobResult",
    "collect",
    "read_jobs",
    "to_csv",
    "to_markdown",
    "write_outputs",
]

CSV_HEADER = ("table", "row", "job", "status", "metric", "value", "paper", "unit", "better", "synthetic")
EVAL_RECORD = "eval.json"  # each job's record, written last by gcmvs.experiments.job
PLAN = "table.json"  # written by `run` into the multirun folder: which table, tiny or not, the command
SYNTHETIC_WARNING = (
    "**Synthetic numbers.** This is the tiny CPU-sized variant: a few training steps on "
    "generated scenes. Its values only test the table machinery (train, test, fuse, score, "
    "collect); they say nothing about the method and must not be compared with the paper."
)
BETTER = {"lower": "↓", "higher": "↑"}
PEER_STATUS = "paper"  # a peer's row: the paper's numbers, no job of ours
PROTOCOL = ("fusion", "epoch_selection")  # eval.json keys the markdown states
SELECTION_TEXT = {
    "test": "the optimal epoch (and the values reported) is the best of every epoch's checkpoint on the DTU "
    "test scans themselves, as the paper did: the epoch is chosen on the test set, an optimistic "
    "protocol",
    "val": "the optimal epoch is chosen on the DTU validation scans (every epoch scored there); only that "
    "epoch is scored on the test scans (a clean protocol, not the paper's)",
}


@dataclass(frozen=True)
class JobResult:
    job: int
    status: str  # ok | failed | missing | incomplete
    metrics: dict[str, float | None]
    reason: str  # why a job is not ok ("" when it is)
    synthetic: bool | None
    protocol: dict = field(default_factory=dict)  # eval.json's fusion and epoch_selection (ok jobs)
    problem: str = ""  # a record that is unreadable or holds non-finite metrics, naming the file


def _json(path: Path) -> dict:
    """The record at ``path``; an unreadable one is a failed job whose ``problem`` names the file."""
    try:
        return read_record(path, strict=True)
    except RecordError as err:
        return {
            "status": "failed",
            "error": f"{path.name} {str(err).removeprefix(f'{path}: ')}",
            "problem": str(err),
        }


def _check_overrides(folder: Path, row_override: tuple[str, ...], row: str) -> None:
    """A job folder of another sweep (or another order) must not be collected as this row."""
    path = folder / ".hydra" / "overrides.yaml"
    if not path.is_file():
        return
    have = set(OmegaConf.to_container(OmegaConf.load(path)))
    lacking = [o for o in row_override if o not in have]
    if lacking:
        raise TableError(
            f"{folder}: the job's overrides ({path}) lack {', '.join(lacking)} of row {row!r}: "
            "is this folder a sweep of another table?"
        )


def _job(folder: Path, job: int) -> JobResult:
    if not folder.is_dir():
        return JobResult(job, "missing", {}, f"no job folder {folder}", None)
    record, train = _json(folder / EVAL_RECORD), _json(folder / RUN_RECORD)
    if record.get("status") == "ok":
        metrics = {
            k: (None if v is None or not math.isfinite(v) else float(v))
            for k, v in (record.get("metrics") or {}).items()
        }
        protocol = {k: record[k] for k in PROTOCOL if record.get(k) is not None}
        bad = sorted(k for k, v in metrics.items() if v is None and record["metrics"][k] is not None)
        problem = f"{folder / EVAL_RECORD}: non-finite metric(s) {', '.join(bad)}" if bad else ""
        return JobResult(job, "ok", metrics, "", record.get("synthetic"), protocol, problem)
    if record.get("status") == "failed":
        reason = record.get("error") or f"{EVAL_RECORD}: failed"
        return JobResult(
            job, "failed", {}, reason, record.get("synthetic"), problem=record.get("problem", "")
        )
    if train.get("status") == "failed":
        return JobResult(
            job,
            "failed",
            {},
            f"training failed: {train.get('error', '')}".strip(),
            None,
            problem=train.get("problem", ""),
        )
    if (folder / "error.log").is_file():
        lines = (folder / "error.log").read_text().strip().splitlines()
        return JobResult(job, "failed", {}, lines[-1] if lines else "error.log", None)
    state = f"training {train['status']}" if train.get("status") else "no metrics.json yet"
    return JobResult(job, "incomplete", {}, f"no {EVAL_RECORD} ({state})", None)


def read_jobs(table: Table, multirun_dir: str | Path) -> list[JobResult]:
    """One :class:`JobResult` per job row of ``table`` from ``multirun_dir`` (folder ``i`` is job ``i``).

    Raises:
        TableError: the folder is not a multirun folder, or a job was made with other overrides.
    """
    root = Path(multirun_dir)
    if not root.is_dir():
        raise TableError(f"{root}: no such multirun folder")
    if not (root / "multirun.yaml").is_file() and not any(p.name.isdigit() for p in root.iterdir()):
        raise TableError(f"{root}: not a Hydra multirun folder (no multirun.yaml, no job folders 0, 1, ...)")
    results = []
    for i, row in enumerate(table.jobs):
        folder = root / str(i)
        if folder.is_dir():
            _check_overrides(folder, row.override, row.name)
        results.append(_job(folder, i))
    return results


def _is_synthetic(root: Path, jobs: list[JobResult]) -> bool:
    plan = _json(root / PLAN)
    if "tiny" in plan:
        return bool(plan["tiny"])
    return any(j.synthetic for j in jobs)


def collect(table: Table, multirun_dir: str | Path) -> tuple[list[dict], list[JobResult], bool]:
    """The long-format records (one per row and metric, :data:`CSV_HEADER`; a peer's row has job ``""``
    and status ``paper``), the jobs, and whether the run is synthetic."""
    jobs = read_jobs(table, multirun_dir)
    synthetic = _is_synthetic(Path(multirun_dir), jobs)
    records = []
    for row, job in _row_jobs(table, jobs):
        for metric in table.metrics.values():
            records.append(
                {
                    "table": table.name,
                    "row": row.name,
                    "job": "" if job is None else job.job,
                    "status": PEER_STATUS if job is None else job.status,
                    "metric": metric.name,
                    "value": None if job is None else job.metrics.get(metric.name),
                    "paper": row.paper[metric.name],
                    "unit": metric.unit,
                    "better": metric.better,
                    "synthetic": synthetic,
                }
            )
    return records, jobs, synthetic


def _row_jobs(table: Table, jobs: list[JobResult]) -> list[tuple[Row, JobResult | None]]:
    """Every row of ``table`` in the paper's order with its job (None for a peer's row)."""
    results = iter(jobs)
    return [(row, None if row.paper_only else next(results)) for row in table.rows]


def _cell(value: float | None) -> str:
    return "" if value is None else f"{value:.6g}"


def to_csv(records: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_HEADER)
    for r in records:
        writer.writerow(
            [
                r["table"],
                r["row"],
                r["job"],
                r["status"],
                r["metric"],
                _cell(r["value"]),
                _cell(r["paper"]),
                r["unit"],
                r["better"],
                str(r["synthetic"]).lower(),
            ]
        )
    return buf.getvalue()


def to_markdown(
    table: Table, records: list[dict], jobs: list[JobResult], synthetic: bool, source: str | Path
) -> str:
    """Ours beside the paper's value for every metric, one line per row; then the jobs that are not ok."""
    lines = [f"# {table.name}: {table.title}", "", f"{table.numbering}. Collected from `{source}`.", ""]
    if synthetic:
        lines += [SYNTHETIC_WARNING, ""]
    head = ["row", "job", "status"]
    for m in table.metrics.values():
        head += [f"{m.label} ({m.unit}, {BETTER[m.better]})", "paper"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    by_row: dict[str, dict[str, dict]] = {}
    for r in records:
        by_row.setdefault(r["row"], {})[r["metric"]] = r
    for row, job in _row_jobs(table, jobs):
        cells = [row.name, "–", PEER_STATUS] if job is None else [row.name, str(job.job), job.status]
        for m in table.metrics:
            r = by_row[row.name][m]
            cells += [_cell(r["value"]) or "–", _cell(r["paper"]) or "–"]
        lines.append("| " + " | ".join(cells) + " |")
    bad = [(row, job) for row, job in zip(table.jobs, jobs, strict=True) if job.status != "ok"]
    lines += ["", f"{len(jobs) - len(bad)} of {len(jobs)} jobs ok."]
    if bad:
        lines += ["", "Jobs not ok:", ""]
        lines += [f"- job {job.job} ({row.name}): **{job.status}** — {job.reason}" for row, job in bad]
    lines += _protocol_lines(jobs)
    notes = [f"{row.name}: {row.note}" for row in table.rows if row.note] + list(table.notes)
    if notes:
        lines += ["", "Notes:", ""] + [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def _protocol_lines(jobs: list[JobResult]) -> list[str]:
    """What the ok jobs fused with and how they chose their epoch, as their eval.json says."""
    lines = []
    fusions = sorted(
        {json.dumps(j.protocol["fusion"], sort_keys=True) for j in jobs if "fusion" in j.protocol}
    )
    if fusions:
        lines.append("Fusion (from the jobs' eval.json): " + "; ".join(f"`{f}`" for f in fusions) + ".")
    for selection in sorted({j.protocol["epoch_selection"] for j in jobs if "epoch_selection" in j.protocol}):
        lines.append(f"Epoch selection `{selection}`: {SELECTION_TEXT.get(selection, selection)}.")
    return ["", *lines] if lines else []


def write_outputs(table: Table, multirun_dir: str | Path, out: str | Path) -> tuple[Path, Path, str]:
    """Collect and write ``out/TABLE.csv`` and ``out/TABLE.md`` atomically; returns both paths and the
    markdown."""
    records, jobs, synthetic = collect(table, multirun_dir)
    out = Path(out)
    markdown = to_markdown(table, records, jobs, synthetic, multirun_dir)
    atomic_write(out / f"{table.name}.csv", to_csv(records).encode())
    atomic_write(out / f"{table.name}.md", markdown.encode())
    return out / f"{table.name}.csv", out / f"{table.name}.md", markdown
