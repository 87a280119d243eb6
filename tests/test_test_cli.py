"""``python -m gcmvs.test``'s command line explains itself: ``--help`` lists its own config groups only (not
the training groups that share ``conf/``), and a wrong ``scenes.root`` is one line naming it, no traceback."""

from __future__ import annotations

import subprocess
import sys

from conftest import CONF


def _test_cli(args: list[str], cwd) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gcmvs.test", *args], cwd=cwd, capture_output=True, text=True, timeout=300
    )


def test_help_lists_only_the_test_groups(tmp_path):
    proc = _test_cli(["--help"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    groups = [
        line.split(":")[0]
        for line in proc.stdout.split("== Configuration groups ==")[1]
        .split("== Config ==")[0]
        .splitlines()[2:]
        if line.strip()
    ]
    assert groups == ["scenes", "paths"]
    presets = sorted(p.stem for p in (CONF / "scenes").glob("*.yaml"))
    assert f"scenes: {', '.join(presets)}" in proc.stdout and "dtu_test" in presets
    assert "scenes=NAME" in proc.stdout and "ckpt_path: ???" in proc.stdout  # usage line, then the config


def test_a_bad_scenes_root_is_one_line(tmp_path):
    (tmp_path / "empty").mkdir()
    for root, says in ((tmp_path / "missing", "not a folder"), (tmp_path / "empty", "scene 'scan1' needs")):
        proc = _test_cli(
            [f"scenes.root={root}", f"ckpt_path={tmp_path / 'w.ckpt'}", f"hydra.run.dir={tmp_path / 'run'}"],
            tmp_path,
        )
        assert proc.returncode == 1
        assert proc.stderr.strip().splitlines() == [proc.stderr.strip()]  # one line
        assert proc.stderr.startswith(f"gcmvs.test: error: scenes.root={root}: {says}"), proc.stderr
