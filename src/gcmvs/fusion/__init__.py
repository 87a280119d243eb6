"""Depth-map fusion of inference outputs into point clouds: the reference's "normal" and "dynamic" filters
and Fusibile (batched torch, CPU or CUDA), an adapter to the external fusibile (gipuma), and PLY output.

``fuse_scene(folder, method)`` fuses one scene folder (:mod:`gcmvs.fusion.scene`); ``python -m gcmvs.fusion``
is its command line.
"""

# name -> submodule, imported on first use: ``python -m gcmvs.fusion`` and the PLY writer's users load only
# what they run (the gipuma adapter, fusibile and the PLY module need nothing of each other).
_LAZY = {
    name: module
    for module, names in {
        "dynamic": ("DYNAMIC_DEFAULTS", "dynamic_filter"),
        "fusibile": ("FUSIBILE_DEFAULTS", "FusibileScene", "fusibile_scene", "fusibile_view"),
        "gipuma": ("GIPUMA_DEFAULTS", "export_gipuma", "gipuma_fuse"),
        "normal": ("NORMAL_DEFAULTS", "normal_filter"),
        "ply": ("ply_name", "write_ply"),
        "reproject": ("Reprojection", "pixel_points", "reproject", "reproject_pixels", "world_points"),
        "scene": ("METHODS", "FusedCloud", "SceneFiles", "fuse_scene", "fusion_params", "scene_files"),
    }.items()
    for name in names
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"gcmvs.fusion.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'gcmvs.fusion' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])


__all__ = [
    "DYNAMIC_DEFAULTS",
    "FUSIBILE_DEFAULTS",
    "GIPUMA_DEFAULTS",
    "METHODS",
    "NORMAL_DEFAULTS",
    "FusedCloud",
    "FusibileScene",
    "Reprojection",
    "SceneFiles",
    "dynamic_filter",
    "export_gipuma",
    "fuse_scene",
    "fusibile_scene",
    "fusibile_view",
    "fusion_params",
    "gipuma_fuse",
    "normal_filter",
    "pixel_points",
    "ply_name",
    "reproject",
    "reproject_pixels",
    "scene_files",
    "world_points",
    "write_ply",
]
