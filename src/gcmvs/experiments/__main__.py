"""``python -m gcmvs.experiments {run,collect} TABLE ...``: run one paper table's sweep, gather its results.

``run TABLE [--tiny] [--dry-run] [--dir DIR] [--out OUT] [KEY=VALUE ...]`` launches every job of the table
as one Hydra multirun of ``python -m gcmvs.experiments.job`` into ``DIR`` (train + test + fuse + score per
job, so ``hydra/launcher=submitit_slurm`` sends whole jobs to SLURM), then collects into ``OUT`` (default
``DIR``).
Extra arguments are overrides of the jobs, e.g. ``data.root=... protocol.scenes_root=...``; ``run --help``
lists what each table needs (:func:`~gcmvs.experiments.tables.needed_overrides`). ``--tiny`` runs the
CPU-sized synthetic variant (``tiny`` in ``experiments/paper_tables.yaml``). ``--dry-run`` starts nothing and
writes nothing: it prints the multirun's command and each job's command as a single run into its folder
``DIR/i`` (a way to rerun one job alone).

``collect TABLE MULTIRUN_DIR [--out OUT]`` writes ``OUT/TABLE.csv`` (long format, one line per row and
metric) and ``OUT/TABLE.md`` (ours beside the paper; missing, failed and incomplete jobs listed).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

from gcmvs.atomic import atomic_write
from gcmvs.cli import HelpFormatter, plain
from gcmvs.experiments.collect import PLAN, read_jobs, write_outputs
from gcmvs.experiments.tables import Table, TableError, load_tables, needed_overrides, sweep_overrides
from gcmvs.runs import BEST_CHECKPOINT, is_finished

__all__ = ["job_command", "job_commands", "main"]


def _needs(tables: dict[str, Table]) -> str:
    """``run --help``'s list of the overrides each table needs (an indented block: kept as it is)."""
    lines = []
    for name, table in tables.items():
        lines += [f"  {name}:", *(f"    {key}=...  {what}" for key, what in needed_overrides(table).items())]
    return (
        "What a run without --tiny must be given, per table (with protocol.ckpt_path=CKPT nothing is "
        "trained: no data.root, no init_ckpt):\n\n" + "\n".join(lines)
    )


def _parser(tables: dict[str, Table]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m gcmvs.experiments",
        description=plain(__doc__.splitlines()[0]),
        formatter_class=HelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser(
        "run",
        help="run a table's jobs (Hydra multirun), then collect them",
        usage="python -m gcmvs.experiments run TABLE [--tiny] [--dry-run] [--dir DIR] "
        "[--out OUT] [KEY=VALUE ...]",
        description="Run every job of a paper table, then collect the table. KEY=VALUE "
        "arguments are overrides of every job, e.g. data.root=/data/dtu.",
        epilog=_needs(tables),
        formatter_class=HelpFormatter,
    )
    run.add_argument("table", choices=list(tables), metavar="TABLE", help=f"one of {', '.join(tables)}")
    run.add_argument("--tiny", action="store_true", help="the CPU-sized synthetic variant (machinery only)")
    run.add_argument(
        "--dry-run",
        action="store_true",
        help="start nothing, write nothing: print the sweep's command and every job's command",
    )
    run.add_argument(
        "--dir",
        type=Path,
        help="multirun folder (default: outputs/experiments/tiny/TABLE with "
        "--tiny, else outputs/experiments/TABLE/<time>)",
    )
    run.add_argument("--out", type=Path, help="folder for TABLE.csv and TABLE.md (default: --dir)")
    col = sub.add_parser(
        "collect",
        help="gather a multirun folder into TABLE.csv and TABLE.md",
        description="Gather every job of a table's multirun folder.",
        formatter_class=HelpFormatter,
    )
    col.add_argument("table", choices=list(tables), metavar="TABLE", help=f"one of {', '.join(tables)}")
    col.add_argument("multirun_dir", type=Path, help="the folder run swept into (its --dir)")
    col.add_argument("--out", type=Path, help="folder for TABLE.csv and TABLE.md (default: MULTIRUN_DIR)")
    return parser


def _shared(table: Table, tiny: bool) -> list[str]:
    """The job overrides every job of ``table`` starts with."""
    shared = [f"+protocol={table.tiny_protocol if tiny else table.protocol}"]
    if tiny:
        shared += [f"+size={table.tiny_size}", *table.tiny_overrides]
    elif table.experiment:
        shared.append(f"+experiment={table.experiment}")
    return shared


def job_command(table: Table, sweep_dir: Path, tiny: bool, overrides: list[str]) -> list[str]:
    """The ``python -m gcmvs.experiments.job -m ...`` command line of ``table``'s jobs."""
    command = [sys.executable, "-m", "gcmvs.experiments.job", "-m", *_shared(table, tiny)]
    if table.sweep:
        command.append(f"+sweep={table.sweep}")
    return [*command, f"hydra.sweep.dir={sweep_dir.resolve()}", *overrides]


def job_commands(table: Table, sweep_dir: Path, tiny: bool, overrides: list[str]) -> list[list[str]]:
    """Job ``i`` of :func:`job_command`'s sweep as a single run into ``sweep_dir/i``, for every job."""
    return [
        [
            sys.executable,
            "-m",
            "gcmvs.experiments.job",
            *_shared(table, tiny),
            *job,
            f"hydra.run.dir={(sweep_dir / str(i)).resolve()}",
            *overrides,
        ]
        for i, job in enumerate(sweep_overrides(table.sweep))
    ]


def _shown(command: list[str]) -> str:
    """A command line as a shell would take it, ``python`` for this interpreter."""
    return shlex.join(["python", *command[1:]])


def _tiny_model(table: Table, sweep_dir: Path) -> tuple[Path, list[str] | None]:
    """A test-time table's tiny variant tests a model trained first, once, by ``gcmvs.train``: its folder,
    and the command that trains it (None once it is trained)."""
    model = (sweep_dir / "model").resolve()
    if is_finished(model):
        return model, None
    return model, [
        sys.executable,
        "-m",
        "gcmvs.train",
        f"+size={table.tiny_size}",
        *table.checkpoint,
        f"hydra.run.dir={model}",
    ]


def _dry_run(table: Table, tiny: bool, sweep_dir: Path, overrides: list[str], train: list[str] | None) -> int:
    print(f"[experiments] {table.name}: {len(table.jobs)} job(s) into {sweep_dir} (dry run: nothing started)")
    if train:
        print(f"[experiments] first, the model to test: {_shown(train)}")
    print(f"[experiments] the sweep: {_shown(job_command(table, sweep_dir, tiny, overrides))}")
    for i, command in enumerate(job_commands(table, sweep_dir, tiny, overrides)):
        print(f"[experiments] job {i}: {_shown(command)}")
    given = {o.split("=", 1)[0].lstrip("+") for o in overrides}
    skip = {"data.root", "init_ckpt"} if "protocol.ckpt_path" in given else set()
    for key, what in ({} if tiny else needed_overrides(table)).items():
        if key not in given | skip:
            print(f"[experiments] not given: {key}=... ({what})")
    return 0


def _run(
    table: Table,
    tiny: bool,
    sweep_dir: Path | None,
    out: Path | None,
    overrides: list[str],
    dry_run: bool = False,
) -> int:
    if sweep_dir is None:
        sweep_dir = (
            Path("outputs/experiments/tiny") / table.name
            if tiny
            else Path("outputs/experiments") / table.name / time.strftime("%Y-%m-%d_%H-%M-%S")
        )
    plan_path = sweep_dir / PLAN
    if plan_path.is_file():
        plan = json.loads(plan_path.read_text())
        if (plan.get("table"), plan.get("tiny")) != (table.name, tiny):
            raise TableError(
                f"{sweep_dir} holds a run of {plan.get('table')} (tiny={plan.get('tiny')}); "
                "not mixing: choose another --dir"
            )
    if (
        table.experiment is None
        and not tiny
        and not any(o.startswith("protocol.ckpt_path=") for o in overrides)
    ):
        trained = f" trained with {' '.join(table.checkpoint)}" if table.checkpoint else ""
        raise TableError(
            f"{table.name} trains nothing: pass protocol.ckpt_path=CKPT (the model to test{trained})"
        )
    train = None
    if table.experiment is None and tiny:
        model, train = _tiny_model(table, sweep_dir)
        overrides = [f"protocol.ckpt_path={model / BEST_CHECKPOINT}", *overrides]
    if dry_run:
        return _dry_run(table, tiny, sweep_dir, overrides, train)
    if train:
        print(f"[experiments] {_shown(train)}", flush=True)
        if subprocess.run(train).returncode != 0:
            raise RuntimeError(f"the tiny model of {table.name} did not train; see {model}")
    command = job_command(table, sweep_dir, tiny, overrides)
    plan = {"table": table.name, "tiny": tiny, "command": ["python", *command[1:]]}
    atomic_write(plan_path, (json.dumps(plan, indent=2) + "\n").encode())
    print(f"[experiments] {table.name}: {len(table.jobs)} job(s) into {sweep_dir}", flush=True)
    print(f"[experiments] {' '.join(plan['command'])}", flush=True)
    code = subprocess.run(command).returncode
    csv_path, md_path, markdown = write_outputs(table, sweep_dir, out or sweep_dir)
    print(markdown, end="")
    print(f"[experiments] {csv_path}, {md_path}")
    if code == 0 and any(job.status != "ok" for job in read_jobs(table, sweep_dir)):
        code = 1  # a failed job records itself and lets the sweep go on
    return code


def main(argv: list[str] | None = None) -> None:
    try:
        tables = load_tables()
        parser = _parser(tables)
        args, overrides = parser.parse_known_args(argv)  # the rest: job overrides, anywhere on the line
        unknown = [o for o in overrides if o.startswith("-") or "=" not in o]
        if unknown or (overrides and args.command != "run"):
            parser.error(f"unrecognized arguments: {' '.join(unknown or overrides)}")
        table = tables[args.table]
        if args.command == "run":
            code = _run(table, args.tiny, args.dir, args.out, overrides, args.dry_run)
            if code != 0:
                print(
                    f"[experiments] {table.name}: the sweep exited with status {code} (failed jobs are "
                    "listed above)",
                    file=sys.stderr,
                )
            raise SystemExit(code)
        csv_path, md_path, markdown = write_outputs(table, args.multirun_dir, args.out or args.multirun_dir)
        print(markdown, end="")
        print(f"[experiments] {csv_path}, {md_path}")
        problems = [job.problem for job in read_jobs(table, args.multirun_dir) if job.problem]
        if problems:  # the table is written, but a corrupt record is an error to look at
            print("\n".join(f"gcmvs.experiments: error: {p}" for p in problems), file=sys.stderr)
            raise SystemExit(1)
    except (TableError, RuntimeError, OSError) as err:
        print(f"gcmvs.experiments: error: {err}", file=sys.stderr)
        raise SystemExit(1) from None


if __name__ == "__main__":
    main()
