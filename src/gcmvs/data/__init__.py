"""MVS file formats (:mod:`gcmvs.data.io`), the DTU / BlendedMVS training datasets and their DataModules."""

from gcmvs.data.errors import DatasetLayoutError, MVSFormatError
from gcmvs.data.io import (
    Camera,
    check_pair_views,
    read_cam,
    read_depth,
    read_gray,
    read_image,
    read_pair,
    read_pfm,
    write_cam,
    write_image,
    write_pair,
    write_pfm,
)

# name -> submodule, imported on first use: the datasets and DataModules pull in torch and Lightning, the
# cache pulls in the scene generator; the file formats need none of them.
_LAZY = {
    **dict.fromkeys(
        (
            "STAGES",
            "BlendedMVSDataset",
            "DTUTrainDataset",
            "depth_hypotheses",
            "dtu_scan_name",
            "stage_pyramid",
        ),
        "datasets",
    ),
    **dict.fromkeys(
        (
            "BlendedMVSDataModule",
            "DTUDataModule",
            "MVSDataModule",
            "SyntheticBlendedMVSDataModule",
            "SyntheticDTUDataModule",
        ),
        "datamodules",
    ),
    **dict.fromkeys(("ensure_synthetic", "prepare_synthetic", "synthetic_name"), "cache"),
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"gcmvs.data.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'gcmvs.data' has no attribute {name!r}")


__all__ = [
    "STAGES",
    "BlendedMVSDataModule",
    "BlendedMVSDataset",
    "Camera",
    "DTUDataModule",
    "DTUTrainDataset",
    "DatasetLayoutError",
    "MVSDataModule",
    "MVSFormatError",
    "SyntheticBlendedMVSDataModule",
    "SyntheticDTUDataModule",
    "check_pair_views",
    "depth_hypotheses",
    "dtu_scan_name",
    "ensure_synthetic",
    "prepare_synthetic",
    "read_cam",
    "read_depth",
    "read_gray",
    "read_image",
    "read_pair",
    "read_pfm",
    "stage_pyramid",
    "synthetic_name",
    "write_cam",
    "write_image",
    "write_pair",
    "write_pfm",
]
