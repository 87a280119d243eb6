"""Point clouds as binary little-endian PLY (x, y, z float32; red, green, blue uint8), the vertex layout the
reference writes with ``plyfile`` and that the DTU MATLAB scorer, the Tanks and Temples toolbox, open3d and
MeshLab read; and the file names the scorers expect."""

from __future__ import annotations

import os
import re

import numpy as np

from gcmvs.atomic import atomic_path

__all__ = ["PLY_VERTEX", "ply_name", "write_ply"]

#: One vertex, packed (15 bytes), little-endian.
PLY_VERTEX = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
)
_PLY_TYPES = {"<f4": "float", "|u1": "uchar"}
_CHUNK = 2**20  # vertices packed and written at a time


def write_ply(path: str | os.PathLike, points: np.ndarray, colours: np.ndarray) -> None:
    """Write a coloured point cloud, replacing ``path`` atomically (:func:`gcmvs.atomic.atomic_path`).

    Args:
        path: target ``.ply`` (parent folders are created).
        points: ``[P, 3]`` coordinates (cast to float32).
        colours: ``[P, 3]`` uint8 RGB.
    """
    points, colours = np.asarray(points), np.asarray(colours)
    if points.ndim != 2 or points.shape[1] != 3 or colours.shape != points.shape:
        raise ValueError(
            f"{os.fspath(path)}: need [P, 3] points and [P, 3] colours, got {points.shape} and "
            f"{colours.shape}"
        )
    if colours.dtype != np.uint8:
        raise ValueError(f"{os.fspath(path)}: colours must be uint8, got {colours.dtype}")
    properties = "".join(f"property {_PLY_TYPES[PLY_VERTEX[n].str]} {n}\n" for n in PLY_VERTEX.names)
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\n{properties}end_header\n"
    with atomic_path(path) as tmp, open(tmp, "xb") as f:
        f.write(header.encode("ascii"))
        for start in range(0, len(points), _CHUNK):  # bounded memory: no copy of a whole large cloud
            # the packed records as bytes: two block copies instead of one strided copy per field
            vertices = np.empty((len(points[start : start + _CHUNK]), PLY_VERTEX.itemsize), np.uint8)
            vertices[:, :12] = np.ascontiguousarray(points[start : start + _CHUNK], "<f4").view(np.uint8)
            vertices[:, 12:] = colours[start : start + _CHUNK]
            vertices.tofile(f)


def ply_name(scene: str, dataset: str = "dtu") -> str:
    """File name the scorer expects for a scene's cloud.

    Args:
        scene: the scene folder name: ``scan{N}`` for DTU, the scene name (e.g. ``Family``) for Tanks and
            Temples.
        dataset: ``"dtu"`` → ``mvsnet{N:03d}_l3.ply`` (the DTU MATLAB scorer's name; the reference's
            dynamic fusion writes ``mvsnet_{N:03d}_l3.ply``, which the scorer does not find); ``"tnt"`` →
            ``{scene}.ply``.
    """
    if dataset == "tnt":
        return f"{scene}.ply"
    if dataset != "dtu":
        raise ValueError(f"unknown dataset {dataset!r}; expected 'dtu' or 'tnt'")
    match = re.fullmatch(r"scan(\d+)", scene)
    if match is None:
        raise ValueError(f"DTU scene folders are named scan<N> (e.g. scan1), got {scene!r}")
    return f"mvsnet{int(match.group(1)):03d}_l3.ply"
