"""The paper's tables, run and collected: ``python -m gcmvs.experiments {run,collect} TABLE``.

``experiments/paper_tables.yaml`` holds the paper's numbers and the override of every row
(:mod:`~gcmvs.experiments.tables`); one job = train + test + fuse + score (:mod:`~gcmvs.experiments.job`,
``eval.json`` in the job folder); :mod:`~gcmvs.experiments.collect` gathers a multirun folder into
``TABLE.csv`` and ``TABLE.md``.
"""

from gcmvs.experiments.collect import CSV_HEADER, collect, read_jobs, write_outputs
from gcmvs.experiments.tables import PAPER_TABLES, Table, TableError, load_tables, sweep_overrides

__all__ = [
    "CSV_HEADER",
    "PAPER_TABLES",
    "Table",
    "TableError",
    "collect",
    "load_tables",
    "read_jobs",
    "sweep_overrides",
    "write_outputs",
]
