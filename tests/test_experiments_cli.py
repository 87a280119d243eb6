"""``python -m gcmvs.experiments run``'s help and dry run: ``--help`` names what each table needs (checked
against the composed configs), ``--dry-run`` prints every job's command, writes nothing, and each printed job
composes to that job's settings."""

from __future__ import annotations

import shlex

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from gcmvs.config import CONF_DIR, register_resolvers
from gcmvs.experiments.__main__ import main
from gcmvs.experiments.tables import load_tables, needed_overrides

TABLES = load_tables()


def _run(args: list[str], capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exit_info:
        main(["run", *args])
    return exit_info.value.code, capsys.readouterr().out


def _required(node, key: str = "") -> set[str]:
    """Keys of a composed (unresolved) config whose value is a ``${required:...}``."""
    if isinstance(node, dict):
        return {k for name, child in node.items() for k in _required(child, f"{key}.{name}" if key else name)}
    return {key} if isinstance(node, str) and node.startswith("${required:") else set()


def test_needed_overrides_are_what_the_composed_configs_leave_open():
    register_resolvers()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        for name, table in TABLES.items():
            overrides = [f"+protocol={table.protocol}"]
            overrides += [f"+experiment={table.experiment}"] if table.experiment else []
            cfg = OmegaConf.to_container(compose("train", overrides=overrides), resolve=False)
            expect = _required(cfg)
            if table.experiment is None:
                expect.add("protocol.ckpt_path")
            elif cfg["data"].get("root", "") is None:
                expect.add("data.root")
            assert set(needed_overrides(table)) == expect, name
    assert set(needed_overrides(TABLES["table3"])) == {
        "data.root",
        "protocol.scenes_root",
        "protocol.gt_root",
    }


def test_run_help_names_each_tables_overrides(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    listed, table = {}, None
    for line in capsys.readouterr().out.splitlines():  # the epilog: "  TABLE:", then "    KEY=...  WHAT"
        if line.startswith("  ") and line.strip()[:-1] in TABLES and line.endswith(":"):
            table = listed.setdefault(line.strip()[:-1], [])
        elif table is not None and line.startswith("    "):
            table.append(line.split("=...")[0].strip())
    assert listed == {name: list(needed_overrides(table)) for name, table in TABLES.items()}


@pytest.mark.parametrize("tiny", [False, True])
def test_dry_run_prints_every_job_and_writes_nothing(tiny, tmp_path, capsys):
    for name, table in TABLES.items():
        sweep = tmp_path / name
        given = [] if tiny else [f"{key}=/given/{key}" for key in needed_overrides(table)]
        code, out = _run(
            [name, "--dry-run", "--dir", str(sweep), *(["--tiny"] if tiny else []), *given], capsys
        )
        assert code == 0 and not sweep.exists() and "not given" not in out, name
        jobs = [line.split(": ", 1)[1] for line in out.splitlines() if line.startswith("[experiments] job ")]
        assert len(jobs) == len(table.jobs), name
        sweep_line = next(line for line in out.splitlines() if "the sweep: " in line)
        assert " -m " in sweep_line and f"hydra.sweep.dir={sweep}" in sweep_line
        for i, (job, row) in enumerate(zip(jobs, table.jobs, strict=True)):
            words = shlex.split(job)
            assert words[:3] == ["python", "-m", "gcmvs.experiments.job"] and "-m" not in words[3:], name
            assert set(row.override) <= set(words) and f"hydra.run.dir={sweep / str(i)}" in words, (name, i)
            assert set(given) <= set(words), (name, i)
        if table.experiment is None and tiny:  # the tiny model of a test-time table: its training is shown
            assert f"first, the model to test: python -m gcmvs.train +size={table.tiny_size}" in out


def test_dry_run_job_composes_to_that_job(tmp_path, capsys):
    _, out = _run(["table4", "--dry-run", "--dir", str(tmp_path / "t4"), "data.root=/d"], capsys)
    jobs = [line.split(": ", 1)[1] for line in out.splitlines() if line.startswith("[experiments] job ")]
    words = [w for w in shlex.split(jobs[4])[3:] if not w.startswith("hydra.")]
    register_resolvers()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=words)
    assert cfg.gc.num_gc_views == 8 and cfg.data.root == "/d"  # the paper's M = 8 row of Table 4
    assert "[experiments] not given: protocol.scenes_root=..." in out


def test_dry_run_of_a_test_time_table_without_checkpoint_fails(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "dir", "--dry-run", "--dir", str(tmp_path / "d")])
    assert exit_info.value.code == 1 and "pass protocol.ckpt_path=CKPT" in capsys.readouterr().err
