"""Synthetic multi-view scenes written in the exact layouts of DTU, BlendedMVS and Tanks and Temples.

``generate(fmt, out, scenes, views, height, width, seed)`` writes a dataset and
``python -m gcmvs.data.synthetic`` is its command line. Scenes are textured primitives on a ground plane,
rendered by ray casting (exact z-depth) with Lambertian shading; :mod:`~gcmvs.data.synthetic.layouts`
describes the file layouts.
"""

from gcmvs.data.synthetic.layouts import (
    FORMATS,
    GENERATOR_VERSION,
    DTUCrop,
    Rig,
    dtu_crop,
    generate,
    synthetic_scene,
)
from gcmvs.data.synthetic.render import Hits, Renderer, shade
from gcmvs.data.synthetic.scene import Scene

__all__ = [
    "FORMATS",
    "GENERATOR_VERSION",
    "DTUCrop",
    "Hits",
    "Renderer",
    "Rig",
    "Scene",
    "dtu_crop",
    "generate",
    "shade",
    "synthetic_scene",
]
