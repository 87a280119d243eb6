"""Depth-map fusion of inference outputs into point clouds: the reference's "normal" and "dynamic" filters
and Fusibile (batched torch, CPU or CUDA), an adapter to the external fusibile (gipuma), and PLY output.

``fuse_scene(folder, method)`` fuses one scene folder (:mod:`gcmvs.fusion.scene`); ``python -m gcmvs.fusion``
is its command line.
"""

from gcmvs.fusion.dynamic import DYNAMIC_DEFAULTS, dynamic_filter
from gcmvs.fusion.fusibile import FUSIBILE_DEFAULTS, FusibileScene, fusibile_scene, fusibile_view
from gcmvs.fusion.gipuma import GIPUMA_DEFAULTS, export_gipuma, gipuma_fuse
from gcmvs.fusion.normal import NORMAL_DEFAULTS, normal_filter
from gcmvs.fusion.ply import ply_name, write_ply
from gcmvs.fusion.reproject import Reprojection, pixel_points, reproject, reproject_pixels, world_points
from gcmvs.fusion.scene import METHODS, FusedCloud, SceneFiles, fuse_scene, fusion_params, scene_files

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
