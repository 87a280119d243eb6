"""Tiny inputs in the real layouts for the command-line tests (tests/test_kill.py, tests/test_cli_faults.py),
and the way those tests run a command: ``python -m MODULE`` in a subprocess, optionally under the kill hook of
``tests/killhook`` (which SIGKILLs the command's process group when it opens a chosen output for writing)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from conftest import REPO

KILL_HOOK = Path(__file__).resolve().parent / "killhook"


def run_module(
    module: str,
    args: list[str],
    cwd: Path,
    timeout: float = 900,
    kill_at: str | None = None,
    watch: Path | None = None,
    log: Path | None = None,
) -> subprocess.CompletedProcess:
    """``python -m MODULE ARGS`` in ``cwd``, in its own session (process group).

    With ``watch``, every file opened for writing below it is listed in ``log``; with ``kill_at`` too, the
    group is SIGKILLed at the first such open whose path matches that regular expression.
    """
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "HYDRA_FULL_ERROR": "0", "WANDB_MODE": "offline"}
    env["PYTHONPATH"] = os.pathsep.join([str(KILL_HOOK), str(REPO / "src"), env.get("PYTHONPATH", "")])
    if watch is not None:
        env.update(GCMVS_KILL_WATCH=str(watch), GCMVS_KILL_LOG=str(log), GCMVS_KILL_AT=kill_at or "")
    # files, not pipes: a helper process outside the group (wandb's service) must not hold the output open
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", module, *args],
            cwd=cwd,
            env=env,
            text=True,
            stdout=out,
            stderr=err,
            start_new_session=True,
        )
        try:
            proc.wait(timeout=timeout)
        finally:
            if proc.poll() is None or kill_at:  # a timeout, or children left by a killed parent
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait()
        out.seek(0)
        err.seek(0)
        return subprocess.CompletedProcess(proc.args, proc.returncode, out.read(), err.read())


def written(log: Path) -> list[Path]:
    """The files the hook saw opened for writing, in order."""
    return [Path(line) for line in log.read_text().splitlines()] if log.is_file() else []


def is_temporary(path: Path) -> bool:
    """The names of the atomic writers' temporary files: ``.{name}.{random}.tmp``."""
    return path.name.startswith(".") and path.name.endswith(".tmp")


def dtu_scan(root: Path, views: int = 4) -> Path:
    """Scan 1 in the DTU test layout (images, cams, pair.txt at 400x300) with its evaluation ground truth
    (``Points/``, ``ObsMask/``) and, in the same folder, the ray-cast depth maps and confidence 1 — so
    ``root/scan1`` is both a ``gcmvs.test`` input and a fusion input whose cloud is the true surface."""
    from gcmvs.data.io import read_cam, write_pfm
    from gcmvs.data.synthetic import Renderer, generate, synthetic_scene

    generate("dtu_test", root, scenes=1, views=views, height=128, width=160, seed=0, progress=False)
    scene, rig = synthetic_scene("dtu_test", 0, 0, views, 128, 160)
    renderer = Renderer(scene)
    folder = root / "scan1"
    for v in range(views):
        cam = read_cam(folder / "cams" / f"{v:08d}_cam.txt")
        depth = renderer.depth(cam.extrinsic, cam.intrinsic, rig.height, rig.width)
        write_pfm(folder / "depth_est" / f"{v:08d}.pfm", depth)
        write_pfm(folder / "confidence" / f"{v:08d}.pfm", np.ones_like(depth))
    return root


def perfect_recon(gt_root: Path, out: Path) -> Path:
    """``out/mvsnet001_l3.ply``: the STL ground truth of scan 1 itself."""
    from gcmvs.evaluation.dtu import read_points
    from gcmvs.fusion.ply import write_ply

    stl = read_points(gt_root / "Points" / "stl" / "stl001_total.ply")
    write_ply(out / "mvsnet001_l3.ply", stl, np.zeros(stl.shape, np.uint8))
    return out


def blendedmvs_set(root: Path) -> tuple[Path, Path]:
    """A BlendedMVS root (2 scenes x 3 views; the second is the validation scene) and predictions equal to
    its ground truth in the ``gcmvs.test`` layout (``pred/{scene}/depth_est/``)."""
    from gcmvs.data.synthetic import generate

    generate("blendedmvs", root / "bld", scenes=2, views=3, height=64, width=80, seed=0, progress=False)
    pred = root / "pred"
    for scene in (root / "bld" / "validation_list.txt").read_text().split():
        maps = root / "bld" / scene / "rendered_depth_maps"
        (pred / scene / "depth_est").mkdir(parents=True)
        for path in maps.glob("*.pfm"):
            (pred / scene / "depth_est" / path.name).write_bytes(path.read_bytes())
    return root / "bld", pred


def write_square_crop(path: Path) -> Path:
    """A Tanks and Temples crop file (``SelectionPolygonVolume``): the square [0.05, 0.35]^2 in x, y, any z in
    [-1, 1]."""
    polygon = [[0.05, 0.05, 0], [0.35, 0.05, 0], [0.35, 0.35, 0], [0.05, 0.35, 0]]
    volume = {
        "class_name": "SelectionPolygonVolume",
        "version_major": 1,
        "version_minor": 0,
        "orthogonal_axis": "Z",
        "axis_min": -1.0,
        "axis_max": 1.0,
        "bounding_polygon": polygon,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(volume))
    return path


def tnt_set(root: Path) -> tuple[Path, Path]:
    """A Tanks and Temples ground-truth root for Barn (a 0.4 m sheet every 5 mm, a crop volume around it, the
    identity alignment) and a reconstruction equal to it (``recon/Barn.ply``)."""
    from gcmvs.fusion.ply import write_ply

    x, y = np.meshgrid(np.arange(0, 0.4, 0.005), np.arange(0, 0.4, 0.005))
    sheet = np.stack([x.ravel(), y.ravel(), 0.02 * np.sin(5 * x.ravel())], 1)
    gt = root / "gt" / "Barn"
    write_ply(gt / "Barn.ply", sheet, np.zeros(sheet.shape, np.uint8))
    write_square_crop(gt / "Barn.json")
    np.savetxt(gt / "Barn_trans.txt", np.eye(4))
    write_ply(root / "recon" / "Barn.ply", sheet, np.zeros(sheet.shape, np.uint8))
    return root / "gt", root / "recon"


def truncate(path: Path, keep: float = 0.5) -> None:
    """Cut ``path`` to ``keep`` of its bytes (an interrupted copy)."""
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
