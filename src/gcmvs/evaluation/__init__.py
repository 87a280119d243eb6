"""Benchmark scoring: DTU point clouds (:mod:`~gcmvs.evaluation.dtu`, the official MATLAB protocol),
BlendedMVS depth maps (:mod:`~gcmvs.evaluation.blendedmvs`) and Tanks and Temples training scenes
(:mod:`~gcmvs.evaluation.tnt`). ``python -m gcmvs.evaluate`` is the command line."""

from gcmvs.evaluation.dtu import (
    DTUGroundTruth,
    evaluate_dtu,
    evaluate_dtu_scans,
    find_reconstructions,
    load_dtu_gt,
    mean_scores,
    reduce_points,
    reduction_index,
    write_scores_csv,
    write_scores_markdown,
)

# imported on first use: the BlendedMVS metrics pull in torch and torchmetrics, the DTU scoring needs neither
_LAZY = {"BLENDEDMVS_SIZE": "blendedmvs", "evaluate_depth_maps": "blendedmvs"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"gcmvs.evaluation.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'gcmvs.evaluation' has no attribute {name!r}")


__all__ = [
    "BLENDEDMVS_SIZE",
    "DTUGroundTruth",
    "evaluate_depth_maps",
    "evaluate_dtu",
    "evaluate_dtu_scans",
    "find_reconstructions",
    "load_dtu_gt",
    "mean_scores",
    "reduce_points",
    "reduction_index",
    "write_scores_csv",
    "write_scores_markdown",
]
