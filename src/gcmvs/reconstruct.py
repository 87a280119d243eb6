"""Depth maps to fused clouds to DTU scores: the one reconstruct-and-score path of the point-cloud callback
(:mod:`gcmvs.lit.pointcloud`), the experiments job (:mod:`gcmvs.experiments.job`) and the demo.

:func:`reconstruct_dtu` fuses each scan's depth maps (``gcmvs.test`` outputs,
:func:`gcmvs.fusion.fuse_scene`), writes the cloud as ``mvsnet{scan:03d}_l3.ply`` (the name the DTU scorer
reads) and scores it against the DTU evaluation ground truth (:func:`gcmvs.evaluation.evaluate_dtu`).

**A scan whose fusion keeps no point** (an early, barely trained network; thresholds too strict) is scored
NaN — ``acc``, ``comp`` and ``overall`` NaN, ``n_fused`` and ``n_points`` 0 — with a warning naming the scan;
it is never dropped and never an error. The means over the scans (:func:`gcmvs.evaluation.mean_scores`) are
then NaN as well: a mean over a subset of the scans would not compare with one over all of them. So the
callback logs NaN for that epoch, the job never picks such an epoch (its choice takes finite scores only) and
records NaN for a single checkpoint, and the demo prints the NaN row.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from gcmvs.fusion import FusedCloud

__all__ = ["empty_scan_row", "reconstruct_dtu"]

log = logging.getLogger("gcmvs.reconstruct")
PathLike = str | os.PathLike


def empty_scan_row(scan: int) -> dict:
    """The scores of a scan whose fusion kept no point (module docstring)."""
    return {"scan": scan, "n_fused": 0, "n_points": 0, "acc": math.nan, "comp": math.nan, "overall": math.nan}


def reconstruct_dtu(
    depth: PathLike,
    scans: Sequence[int],
    gt_root: PathLike,
    out: PathLike,
    fusion: Mapping | None = None,
    device=None,
    tag: str = "DTU",
    on_cloud: Callable[[int, FusedCloud], None] | None = None,
) -> list[dict]:
    """Fuse, write and score every scan of ``scans``.

    Args:
        depth: the ``gcmvs.test`` output folder holding ``scan{n}/`` (depth maps, confidences, cams,
            pair.txt).
        scans: DTU scan numbers.
        gt_root: the DTU evaluation root (``Points/stl/``, ``ObsMask/``); every scan's files are checked
            before the first fusion.
        out: where the clouds go (``mvsnet{n:03d}_l3.ply``, each replaced atomically).
        fusion: :func:`gcmvs.fusion.fuse_scene`'s ``method`` and thresholds, e.g. ``{"method": "fusibile"}``;
            empty: normal fusion with its defaults.
        device: where to fuse (None: CUDA when available, else the CPU).
        tag: what the log lines start with (e.g. ``point-cloud metrics, epoch 3``).
        on_cloud: called with each scan number and its fused cloud once it is written (e.g. to draw it).

    Returns:
        one row per scan, in order: ``{"scan", "n_fused", **evaluate_dtu(...)}``, or :func:`empty_scan_row`.
    """
    from gcmvs.evaluation import evaluate_dtu, load_dtu_gt
    from gcmvs.evaluation.dtu import dtu_gt_files
    from gcmvs.fusion import fuse_scene, ply_name

    fusion = dict(fusion or {})
    missing = [p for scan in scans for p in dtu_gt_files(gt_root, scan) if not p.is_file()]
    if missing:
        raise FileNotFoundError(
            f"{missing[0]}: DTU evaluation ground truth not found ({len(missing)} "
            f"file(s) missing for scans {list(scans)})"
        )
    rows = []
    for scan in scans:
        name = f"scan{scan}"
        cloud = fuse_scene(Path(depth) / name, device=device, progress=False, **fusion)
        cloud.write(Path(out) / ply_name(name))
        if on_cloud is not None:
            on_cloud(scan, cloud)
        n_fused = len(cloud.points)
        if n_fused == 0:
            log.warning(
                "%s: %s: fusion kept 0 points (%s, %d views): scored NaN", tag, name, fusion, len(cloud.kept)
            )
            rows.append(empty_scan_row(scan))
            continue
        row = {"scan": scan, "n_fused": n_fused, **evaluate_dtu(cloud.points, load_dtu_gt(gt_root, scan))}
        counts = (
            f"{n_fused:,} fused points, {row['n_points']:,} after the 0.2 mm reduction, "
            f"{row['n_points_in_mask']:,} in the observation mask, {row['n_gt_above_plane']:,} GT "
            f"points above the plane"
        )
        if math.isnan(row["overall"]):
            log.warning("%s: %s: no distance below 20 mm (%s): NaN", tag, name, counts)
        else:
            log.info(
                "%s: %s: acc %.3f mm, comp %.3f mm, overall %.3f mm (%s)",
                tag,
                name,
                row["acc"],
                row["comp"],
                row["overall"],
                counts,
            )
        rows.append(row)
    return rows
