"""MVS file formats (:mod:`gcmvs.data.io`) and the DTU / BlendedMVS training datasets."""

from gcmvs.data.errors import MVSFormatError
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

_DATASET_NAMES = ("STAGES", "BlendedMVSDataset", "DTUTrainDataset", "depth_hypotheses", "stage_pyramid")


def __getattr__(name: str):
    # The datasets pull in torch; the file formats and the scene generator do not need it.
    if name in _DATASET_NAMES:
        from gcmvs.data import datasets

        return getattr(datasets, name)
    raise AttributeError(f"module 'gcmvs.data' has no attribute {name!r}")


__all__ = [
    "STAGES",
    "BlendedMVSDataset",
    "Camera",
    "DTUTrainDataset",
    "MVSFormatError",
    "check_pair_views",
    "depth_hypotheses",
    "read_cam",
    "read_depth",
    "read_gray",
    "read_image",
    "read_pair",
    "read_pfm",
    "stage_pyramid",
    "write_cam",
    "write_image",
    "write_pair",
    "write_pfm",
]
