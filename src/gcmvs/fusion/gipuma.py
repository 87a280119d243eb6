"""Adapter to the external ``fusibile`` (YoYo000/fusibile, CUDA only, not shipped): the reference's gipuma
fusion path (reference-implementation §6.3, evaluation-protocols §4.3).

1. Probability filter: ``depth[confidence < prob_threshold] = 0`` (kept in memory; the reference also saves
   it as ``depth_est/{id}_prob_filtered.pfm``).
2. Gipuma layout in a work folder (default ``{scene}/points_mvsnet/``)::

       images/{v:08d}.jpg             the scene's images, copied
       cams/{v:08d}.jpg.P             3×4 P = K·E[:3] as text, one row per line
       2333__{v:08d}/disp.dmb         the filtered depth
       2333__{v:08d}/normals.dmb      fake normals (1, 1, 1)/√3 where depth > 0, else 0

   ``.dmb``: little-endian int32 header ``type = 1, height, width, channels``, then float32 data,
   multi-channel data channel-first (``[C, H, W]``).
3. ``fusibile -input_folder W/ -p_folder W/cams/ -images_folder W/images/ --depth_min=0.001
   --depth_max=100000 --normal_thresh=360 --disp_thresh=D --num_consistent=N`` (``normal_thresh=360``
   disables the normal test; fusibile compares every other view of the scene, not the pair.txt subset).
4. fusibile writes ``W/consistencyCheck-<time>/final3d_model.ply``; it is moved to the requested name.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from gcmvs.atomic import atomic_write
from gcmvs.data.errors import MVSFormatError
from gcmvs.data.io import read_cam, read_depth, read_pfm
from gcmvs.fusion.scene import SceneFiles, scene_files

__all__ = [
    "FUSIBILE_ENV",
    "GIPUMA_DEFAULTS",
    "dmb_bytes",
    "export_gipuma",
    "fusibile_command",
    "gipuma_fuse",
    "projection_text",
    "resolve_fusibile",
]

#: GC-MVSNet ``test_dtu.sh``: no probability filtering, disparity threshold 0.09 px, 2 consistent views.
GIPUMA_DEFAULTS = {"prob_threshold": 0.0, "disp_thresh": 0.09, "num_consistent": 2}
#: Environment variable naming the fusibile executable when none is passed.
FUSIBILE_ENV = "GCMVS_FUSIBILE"


def dmb_bytes(array: np.ndarray) -> bytes:
    """A gipuma ``.dmb`` file of ``[H, W]`` or ``[H, W, C]`` data (module docstring)."""
    array = np.asarray(array)
    if array.ndim not in (2, 3):
        raise ValueError(f"dmb: expected [H, W] or [H, W, C] data, got shape {array.shape}")
    h, w = array.shape[:2]
    c = 1 if array.ndim == 2 else array.shape[2]
    data = array if array.ndim == 2 else array.transpose(2, 0, 1)
    return np.array([1, h, w, c], "<i4").tobytes() + np.ascontiguousarray(data, "<f4").tobytes()


def projection_text(K: np.ndarray, E: np.ndarray) -> str:
    """The ``.P`` file of a camera: ``K · E[:3]`` (3×4), one row per line, full float64 precision."""
    P = np.asarray(K, np.float64) @ np.asarray(E, np.float64)[:3]
    return "".join(" ".join(repr(float(x)) for x in row) + "\n" for row in P)


def _fake_normals(depth: np.ndarray) -> np.ndarray:
    return np.repeat((depth > 0)[..., None] / np.sqrt(3.0), 3, axis=2).astype(np.float32)


def _check_shape(path: Path, shape: tuple[int, ...], want: tuple[int, ...], what: str) -> None:
    if shape != want:
        raise MVSFormatError.at(path, f"{what} has shape {list(shape)}, but its depth map has {list(want)}")


def export_gipuma(files: SceneFiles, work_dir: str | os.PathLike, *, prob_threshold: float = 0.0) -> Path:
    """Write the gipuma layout of every view of a scene (module docstring, steps 1–2).

    Args:
        files: the scene (:func:`~gcmvs.fusion.scene.scene_files`); every view needs all four files here.
        work_dir: the gipuma folder (created).
        prob_threshold: depth is dropped where ``confidence < prob_threshold``.

    Returns:
        ``work_dir``.
    """
    work = Path(work_dir)
    files.require_all("gipuma")
    for v in files.views:
        depth, conf = read_depth(files.depth(v)), read_pfm(files.confidence(v))
        _check_shape(files.confidence(v), conf.shape, depth.shape, "the confidence map")
        depth = np.where(conf < prob_threshold, 0, depth).astype(np.float32)
        cam = read_cam(files.cam(v))
        image = files.image(v).name
        work.joinpath("images").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(files.image(v), work / "images" / image)
        atomic_write(work / "cams" / f"{image}.P", projection_text(cam.intrinsic, cam.extrinsic).encode())
        atomic_write(work / f"2333__{v:08d}" / "disp.dmb", dmb_bytes(depth))
        atomic_write(work / f"2333__{v:08d}" / "normals.dmb", dmb_bytes(_fake_normals(depth)))
    return work


def resolve_fusibile(executable: str | os.PathLike | None) -> Path:
    """The fusibile executable: ``executable``, else ``$GCMVS_FUSIBILE``.

    Raises:
        FileNotFoundError: none configured, or the path is not an executable file.
    """
    chosen = executable if executable is not None else os.environ.get(FUSIBILE_ENV)
    if not chosen:
        raise FileNotFoundError(
            f"gipuma fusion needs the fusibile executable (CUDA; build YoYo000/fusibile, "
            f"gcmvs does not ship it): pass its path (--fusibile PATH) or set "
            f"{FUSIBILE_ENV}"
        )
    path = Path(chosen)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: fusibile executable not found")
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f"{path}: fusibile is not executable (chmod +x?)")
    return path


def fusibile_command(
    executable: str | os.PathLike,
    work_dir: str | os.PathLike,
    *,
    disp_thresh: float = 0.09,
    num_consistent: int = 2,
) -> list[str]:
    """The reference's fusibile call (module docstring, step 3); folders end with a separator as there."""
    work = os.path.join(os.fspath(work_dir), "")
    return [
        os.fspath(executable),
        "-input_folder",
        work,
        "-p_folder",
        os.path.join(work, "cams", ""),
        "-images_folder",
        os.path.join(work, "images", ""),
        "--depth_min=0.001",
        "--depth_max=100000",
        "--normal_thresh=360",
        f"--disp_thresh={disp_thresh}",
        f"--num_consistent={int(num_consistent)}",
    ]


def gipuma_fuse(
    folder: str | os.PathLike,
    out: str | os.PathLike,
    *,
    fusibile: str | os.PathLike | None = None,
    prob_threshold: float = 0.0,
    disp_thresh: float = 0.09,
    num_consistent: int = 2,
    work_dir: str | os.PathLike | None = None,
) -> Path:
    """Fuse a scene with fusibile (module docstring); defaults are GC-MVSNet's DTU settings.

    Args:
        folder: the scene folder (:mod:`gcmvs.fusion.scene`).
        out: the PLY to write (e.g. :func:`~gcmvs.fusion.ply.ply_name`).
        fusibile: the executable; ``None``: ``$GCMVS_FUSIBILE``.
        prob_threshold, disp_thresh, num_consistent: the reference's ``--prob_threshold``,
            ``--disp_threshold`` and ``--num_consistent`` (an integer: fusibile parses it with ``%d``).
        work_dir: the gipuma folder; ``None``: ``{folder}/points_mvsnet``.

    Returns:
        ``out``.
    """
    executable = resolve_fusibile(fusibile)
    files = scene_files(folder)
    work = export_gipuma(
        files,
        work_dir if work_dir is not None else files.folder / "points_mvsnet",
        prob_threshold=prob_threshold,
    )
    cmd = fusibile_command(executable, work, disp_thresh=disp_thresh, num_consistent=num_consistent)
    proc = subprocess.run(cmd, capture_output=True, text=True)
    tail = (proc.stdout + proc.stderr)[-2000:]
    if proc.returncode != 0:
        raise RuntimeError(f"{executable} failed with exit status {proc.returncode}:\n{tail}")
    results = sorted(work.glob("consistencyCheck-*/final3d_model.ply"), key=lambda p: p.stat().st_mtime)
    if not results:
        raise RuntimeError(
            f"{executable} wrote no {work}/consistencyCheck-*/final3d_model.ply (a fusibile "
            f"built for another GPU architecture reports 0 points):\n{tail}"
        )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(results[-1], out)
    return out
