"""gcmvs.runs: the run-folder contract — status from metrics.json (missing and unreadable records alike mean
"not finished"; the strict reader names the file), the newest checkpoint, and the same-command resume search
(ckpt_path=last end to end: tests/test_train.py)."""

from __future__ import annotations

import os

import pytest
import yaml

from gcmvs.atomic import write_json
from gcmvs.runs import (
    RUN_RECORD,
    RecordError,
    comparable_overrides,
    is_finished,
    newest_checkpoint,
    read_record,
    resumable_checkpoint,
    run_status,
)


def test_status_of_missing_unreadable_and_written_records(tmp_path):
    assert run_status(tmp_path) is None and not is_finished(tmp_path)
    assert read_record(tmp_path / "x.json") == {}
    (tmp_path / RUN_RECORD).write_text('{"status": "finish')  # a foreign, truncated file
    assert run_status(tmp_path) is None
    with pytest.raises(RecordError, match=rf"^{tmp_path / RUN_RECORD}: unreadable"):
        read_record(tmp_path / RUN_RECORD, strict=True)
    (tmp_path / RUN_RECORD).write_text("[1, 2]")
    with pytest.raises(RecordError, match="not an object"):
        read_record(tmp_path / RUN_RECORD, strict=True)
    write_json(tmp_path / RUN_RECORD, {"status": "failed", "step": 3})
    assert run_status(tmp_path) == "failed" and not is_finished(tmp_path)
    write_json(tmp_path / RUN_RECORD, {"status": "finished"})
    assert is_finished(tmp_path)


def _run(folder, overrides, ckpt_mtime=None, status=None):
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    if status:
        write_json(folder / RUN_RECORD, {"status": status})
    if ckpt_mtime is not None:
        ckpt = folder / "checkpoints" / "last.ckpt"
        ckpt.parent.mkdir()
        ckpt.write_bytes(b"")
        os.utime(ckpt, (ckpt_mtime, ckpt_mtime))
        return ckpt
    return None


def test_resume_search_takes_the_newest_unfinished_run_of_the_same_command(tmp_path):
    same = ["+experiment=smoke", "seed=1"]
    assert comparable_overrides(
        ["seed=1", "ckpt_path=last", "hydra.run.dir=x", "paths.log_dir=y", "+experiment=smoke"]
    ) == sorted(same)
    old = _run(tmp_path / "a", same, ckpt_mtime=1000)
    new = _run(tmp_path / "b", [*same, "paths.cache_dir=z"], ckpt_mtime=2000)  # where things go: same command
    _run(tmp_path / "c", same, ckpt_mtime=3000, status="finished")  # finished: never resumed
    _run(tmp_path / "d", ["+experiment=smoke", "seed=2"], ckpt_mtime=4000)  # another command
    _run(tmp_path / "e", same)  # no checkpoint
    assert resumable_checkpoint(tmp_path, [*same, "ckpt_path=last"]) == new
    assert resumable_checkpoint(tmp_path, same, exclude=tmp_path / "b") == old
    assert resumable_checkpoint(tmp_path, ["seed=3"]) is None
    hpc = tmp_path / "a" / "hpc_ckpt_1.ckpt"  # a SLURM requeue checkpoint written after last.ckpt
    hpc.write_bytes(b"")
    os.utime(hpc, (1500, 1500))
    assert newest_checkpoint(tmp_path / "a") == hpc and newest_checkpoint(tmp_path / "e") is None
