"""``python -m gcmvs.experiments {run,collect} TABLE ...``: run one paper table's sweep, gather its results.

``run TABLE [--tiny] [--dir DIR] [--out OUT] [KEY=VALUE ...]`` launches every job of the table as one Hydra
multirun of ``python -m gcmvs.experiments.job`` into ``DIR`` (train + test + fuse + score per job, so
``hydra/launcher=submitit_slurm`` sends whole jobs to SLURM), then collects into ``OUT`` (default ``DIR``).
Extra arguments are overrides of the jobs, e.g. ``data.root=... protocol.scenes_root=...``. ``--tiny`` runs
the CPU-sized synthetic variant (``tiny`` in ``experiments/paper_tables.yaml``).

``collect TABLE MULTIRUN_DIR [--out OUT]`` writes ``OUT/TABLE.csv`` (long format, one line per row and
metric) and ``OUT/TABLE.md`` (ours beside the paper; missing, failed and incomplete jobs listed).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from gcmvs.atomic import atomic_write
from gcmvs.experiments.collect import PLAN, read_jobs, write_outputs
from gcmvs.experiments.tables import Table, TableError, load_tables
from gcmvs.runs import BEST_CHECKPOINT, is_finished

__all__ = ["job_command", "main"]


def _parser(names: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m gcmvs.experiments", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a table's jobs (Hydra multirun), then collect them",
                         usage="python -m gcmvs.experiments run TABLE [--tiny] [--dir DIR] [--out OUT] "
                               "[KEY=VALUE ...]",
                         description="Run every job of a paper table, then collect the table. KEY=VALUE "
                                     "arguments are overrides of every job, e.g. data.root=/data/dtu.")
    run.add_argument("table", choices=names)
    run.add_argument("--tiny", action="store_true", help="the CPU-sized synthetic variant (machinery only)")
    run.add_argument("--dir", type=Path, help="multirun folder (default: outputs/experiments/tiny/TABLE with "
                                              "--tiny, else outputs/experiments/TABLE/<time>)")
    run.add_argument("--out", type=Path, help="folder for TABLE.csv and TABLE.md (default: --dir)")
    col = sub.add_parser("collect", help="gather a multirun folder into TABLE.csv and TABLE.md",
                         description="Gather every job of a table's multirun folder.")
    col.add_argument("table", choices=names)
    col.add_argument("multirun_dir", type=Path)
    col.add_argument("--out", type=Path, help="folder for TABLE.csv and TABLE.md (default: MULTIRUN_DIR)")
    return parser


def job_command(table: Table, sweep_dir: Path, tiny: bool, overrides: list[str]) -> list[str]:
    """The ``python -m gcmvs.experiments.job -m ...`` command line of ``table``'s jobs."""
    command = [sys.executable, "-m", "gcmvs.experiments.job", "-m",
               f"+protocol={table.tiny_protocol if tiny else table.protocol}"]
    if tiny:
        command += [f"+size={table.tiny_size}", *table.tiny_overrides]
    elif table.experiment:
        command.append(f"+experiment={table.experiment}")
    if table.sweep:
        command.append(f"+sweep={table.sweep}")
    return [*command, f"hydra.sweep.dir={sweep_dir.resolve()}", *overrides]


def _tiny_checkpoint(table: Table, sweep_dir: Path) -> Path:
    """A test-time table's tiny variant tests a model trained first, once, by ``gcmvs.train``."""
    model = (sweep_dir / "model").resolve()
    if not is_finished(model):
        command = [sys.executable, "-m", "gcmvs.train", f"+size={table.tiny_size}", *table.checkpoint,
                   f"hydra.run.dir={model}"]
        print(f"[experiments] {' '.join(['python', *command[1:]])}", flush=True)
        if subprocess.run(command).returncode != 0:
            raise RuntimeError(f"the tiny model of {table.name} did not train; see {model}")
    return model / BEST_CHECKPOINT


def _run(table: Table, tiny: bool, sweep_dir: Path | None, out: Path | None, overrides: list[str]) -> int:
    if sweep_dir is None:
        sweep_dir = (Path("outputs/experiments/tiny") / table.name if tiny else
                     Path("outputs/experiments") / table.name / time.strftime("%Y-%m-%d_%H-%M-%S"))
    plan_path = sweep_dir / PLAN
    if plan_path.is_file():
        plan = json.loads(plan_path.read_text())
        if (plan.get("table"), plan.get("tiny")) != (table.name, tiny):
            raise TableError(f"{sweep_dir} holds a run of {plan.get('table')} (tiny={plan.get('tiny')}); "
                             "not mixing: choose another --dir")
    if table.experiment is None and not tiny and not any(o.startswith("protocol.ckpt_path=")
                                                         for o in overrides):
        trained = f" trained with {' '.join(table.checkpoint)}" if table.checkpoint else ""
        raise TableError(f"{table.name} trains nothing: pass protocol.ckpt_path=CKPT (the model to test"
                         f"{trained})")
    if table.experiment is None and tiny:
        overrides = [f"protocol.ckpt_path={_tiny_checkpoint(table, sweep_dir)}", *overrides]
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
        parser = _parser(list(tables))
        args, overrides = parser.parse_known_args(argv)  # the rest: job overrides, anywhere on the line
        unknown = [o for o in overrides if o.startswith("-") or "=" not in o]
        if unknown or (overrides and args.command != "run"):
            parser.error(f"unrecognized arguments: {' '.join(unknown or overrides)}")
        table = tables[args.table]
        if args.command == "run":
            code = _run(table, args.tiny, args.dir, args.out, overrides)
            if code != 0:
                print(f"[experiments] {table.name}: the sweep exited with status {code} (failed jobs are "
                      "listed above)", file=sys.stderr)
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
