"""gcmvs.atomic: the one atomic writer — a file or folder is replaced only by a complete new one, a failed
writer leaves the old content and no temporary behind."""

from __future__ import annotations

import json
import os

import pytest

from gcmvs.atomic import atomic_folder, atomic_path, atomic_write, partial_folders, write_json


def test_file_is_replaced_only_when_the_body_succeeds(tmp_path):
    target = tmp_path / "sub" / "out.bin"  # the parent folder is created
    atomic_write(target, b"old")
    with pytest.raises(RuntimeError, match="half"), atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp.name.startswith(".out.bin.") and tmp.name.endswith(".tmp")
        tmp.write_bytes(b"ne")
        raise RuntimeError("half written")
    assert target.read_bytes() == b"old"
    assert os.listdir(target.parent) == ["out.bin"]
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"new")
        assert target.read_bytes() == b"old"  # readers see the old file until the body is done
    assert target.read_bytes() == b"new" and os.listdir(target.parent) == ["out.bin"]


def test_write_json_round_trips_sorted(tmp_path):
    write_json(tmp_path / "r.json", {"b": 1, "a": [1.5, None], "p": tmp_path})
    text = (tmp_path / "r.json").read_text()
    assert json.loads(text) == {"a": [1.5, None], "b": 1, "p": str(tmp_path)}
    assert text.index('"a"') < text.index('"b"') and text.endswith("\n")


def test_folder_is_replaced_whole_or_not_at_all(tmp_path):
    target = tmp_path / "data"
    target.mkdir()
    (target / "old.txt").write_text("old")
    with pytest.raises(KeyboardInterrupt), atomic_folder(target) as partial:
        (partial / "new.txt").write_text("new")
        raise KeyboardInterrupt  # killed half way
    assert sorted(os.listdir(target)) == ["old.txt"] and partial_folders(target) == []
    with atomic_folder(target) as partial:
        assert partial in partial_folders(target) and not any(partial.iterdir())
        (partial / "new.txt").write_text("new")
    assert sorted(os.listdir(target)) == ["new.txt"]
    assert sorted(os.listdir(tmp_path)) == ["data"]  # the old folder is gone, no partial left
    stale = tmp_path / ".data.partial-4242-deadbeef"  # what a killed process leaves
    stale.mkdir()
    assert partial_folders(target) == [stale] and partial_folders(tmp_path / "other") == []
