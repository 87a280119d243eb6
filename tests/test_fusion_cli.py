"""``python -m gcmvs.fusion`` over several scenes in one call: a root of scene folders (or several folders)
gives each scene the cloud it gets alone, in name order, with a bar over the scenes; a failing scene is named
on one line, the others are still fused, and nothing half-written is left."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from gcmvs.data.io import read_pfm, write_pair, write_pfm
from gcmvs.fusion.__main__ import main as cli

ARGS = ["--method", "normal", "--conf", "0.5", "--thres-view", "3", "--device", "cpu"]


@pytest.fixture
def root(gt_scan, tmp_path):
    """``scan1`` (GT depth, confidence 1) and ``scan10`` (the same depth, random confidence: another cloud),
    3 reference views each (fast)."""
    root = tmp_path / "depths"
    shutil.copytree(gt_scan["folder"], root / "scan1")
    write_pair(root / "scan1" / "pair.txt", {v: [(s, 1.0) for s in range(8) if s != v] for v in range(3)})
    shutil.copytree(root / "scan1", root / "scan10")
    rng = np.random.default_rng(0)
    for v in range(8):
        path = root / "scan10" / "confidence" / f"{v:08d}.pfm"
        write_pfm(path, rng.random(read_pfm(path).shape, np.float32))
    (root / "normal_fusion").mkdir()  # not a scene (no pair.txt): skipped
    return root


def test_root_fuses_every_scene_as_it_fuses_alone(root, tmp_path, capsys):
    alone = {}
    for scan in ("scan1", "scan10"):
        alone[scan] = tmp_path / f"{scan}.ply"
        cli([str(root / scan), "--out", str(alone[scan]), *ARGS, "--quiet"])
    capsys.readouterr()

    cli([str(root), "--out-dir", str(tmp_path / "all"), *ARGS])
    out, err = capsys.readouterr()
    fused = {"scan1": tmp_path / "all" / "mvsnet001_l3.ply", "scan10": tmp_path / "all" / "mvsnet010_l3.ply"}
    for scan, path in fused.items():
        assert path.read_bytes() == alone[scan].read_bytes(), scan  # byte for byte: same points, same order
    assert alone["scan1"].read_bytes() != alone["scan10"].read_bytes()
    assert [line.split(":")[0] for line in out.splitlines()] == ["scan1", "scan10"]
    assert "normal fusion" in err and "2/2" in err  # the bar over the scenes

    cli([str(root / "scan10"), str(root / "scan1"), "--out-dir", str(tmp_path / "listed"), *ARGS, "--quiet"])
    for scan, path in fused.items():
        assert (tmp_path / "listed" / path.name).read_bytes() == alone[scan].read_bytes(), scan


def test_failed_scene_is_named_and_the_others_are_fused(root, tmp_path, capsys):
    shutil.copytree(root / "scan1", root / "scan4")
    (root / "scan4" / "depth_est" / "00000005.pfm").unlink()
    out_dir = tmp_path / "all"
    with pytest.raises(SystemExit) as exit_info:
        cli([str(root), "--out-dir", str(out_dir), *ARGS, "--quiet"])
    out, err = capsys.readouterr()
    assert exit_info.value.code == 1
    assert [line.split(":")[0] for line in out.splitlines()] == ["scan1", "scan10"]  # scan4 in between failed
    (line,) = [line for line in err.splitlines() if "scan4:" in line]
    assert line.startswith("gcmvs.fusion: error: scan4: ") and "depth_est/00000005.pfm: missing" in line
    assert "1 of 3 scenes failed: scan4" in err and "Traceback" not in err
    assert sorted(p.name for p in out_dir.iterdir()) == ["mvsnet001_l3.ply", "mvsnet010_l3.ply"]


def test_bad_command_lines_fail_before_any_fusion(root, tmp_path, capsys):
    shutil.copytree(root / "scan1", tmp_path / "other" / "scan1")
    for args, message in (
        ([str(root), "--out", str(tmp_path / "one.ply")], "--out names one file but 2 scenes are given"),
        ([str(root), str(tmp_path / "other"), "--out-dir", str(tmp_path / "all")], "would both write"),
        ([str(tmp_path / "missing")], "missing: no such folder"),
        ([str(tmp_path / "other" / "scan1" / "cams")], "not a scene folder"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            cli([*args, *ARGS, "--quiet"])
        assert exit_info.value.code == 1 and message in capsys.readouterr().err, args
    assert not (tmp_path / "all").exists() and not (tmp_path / "one.ply").exists()
