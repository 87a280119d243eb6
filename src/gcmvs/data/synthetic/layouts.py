"""Synthetic datasets in the exact layouts of DTU (training and test), BlendedMVS and Tanks and Temples.

Every format is built from the same pieces: a random :class:`~gcmvs.data.synthetic.scene.Scene`, a camera rig,
one ray cast per view (:class:`~gcmvs.data.synthetic.render.Renderer`), Lambertian shading, the MVSNet view
selection, and the file writers of :mod:`gcmvs.data.io`. All randomness comes from ``numpy`` generators seeded
with ``(seed, format stream, scene index)``, so a seed fixes every file; ``dtu`` and ``dtu_test`` share their
streams and therefore describe the same scans.

DTU geometry at scale ``s = W / 640`` (``H = 512 s``): the raw ground truth and the test images are
``1600 s × 1200 s``; the training images are the ``W × H`` centre crop of the half-size raw grid, offset
``(ox, oy) = ((800 s - W) // 2, (600 s - H) // 2)`` (80, 44 at s = 1). Nearest-resizing keeps every second raw
pixel, so training pixel ``(x, y)`` is raw pixel ``(2 (x + ox), 2 (y + oy))`` and the raw camera is
``K_raw = raw_from_crop(K_crop, (ox, oy))``. One raw ray cast per view therefore serves the raw depth, the
test image and (strided) the seven training images.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gcmvs.atomic import atomic_path
from gcmvs.data.io import Camera, write_cam, write_image, write_pair, write_pfm
from gcmvs.data.synthetic.cameras import (
    camera_centres,
    cap_directions,
    look_at,
    orbit_directions,
    pinhole,
    raw_from_crop,
    scale_intrinsics,
)
from gcmvs.data.synthetic.evalgt import stl_points, write_dtu_eval_gt
from gcmvs.data.synthetic.render import Hits, Renderer, shade
from gcmvs.data.synthetic.scene import (
    EASY,
    Scene,
    SceneStyle,
    light_directions,
    make_scene,
    random_world_from_table,
    sample_surface,
)
from gcmvs.data.synthetic.viewselect import pair_scores, select_pairs, visibility

__all__ = [
    "STYLES",
    "DTU_DEPTH_INTERVAL",
    "DTU_DEPTH_MIN",
    "DTU_NUM_DEPTH",
    "DTU_TEST_LIGHT",
    "FORMATS",
    "GENERATOR_VERSION",
    "DTUCrop",
    "Rig",
    "check_style",
    "dtu_crop",
    "generate",
    "scene_name",
    "synthetic_scene",
]

FORMATS = ("dtu", "dtu_test", "blendedmvs", "tnt")
#: Scene styles (BlendedMVS layout only besides the default): ``easy`` is one or two convex objects with a
#: high-contrast texture, seen from a 60° arc of cameras (neighbours ~4° apart at 16 views, so most pixels
#: reproject inside the source images) further away with a longer focal length (a smaller depth span).
STYLES = ("default", "easy")
GENERATOR_VERSION = 1  # bump when the files for a given seed change, so that cached datasets are rebuilt

DTU_DEPTH_MIN, DTU_DEPTH_INTERVAL, DTU_NUM_DEPTH = 425.0, 2.5, 192
DTU_TEST_LIGHT = 3  # the MVSNet DTU test images are the rectified images of light 3
BLENDEDMVS_NUM_DEPTH = 128
NUM_NEIGHBOURS = 10
PAIR_SAMPLES = 3000  # surface points used for the view-selection scores

# Seed streams: dtu and dtu_test share one, so that they describe the same scans.
_STREAMS = {"dtu": 0, "dtu_test": 0, "blendedmvs": 1, "tnt": 2}
# Directions of DTU's 7 lights in the table frame (azimuth, elevation; degrees); light 3 is overhead.
_DTU_LIGHTS_AZ = np.array([-150.0, -90.0, -30.0, 0.0, 30.0, 90.0, 150.0])
_DTU_LIGHTS_EL = np.array([35.0, 50.0, 40.0, 80.0, 40.0, 50.0, 35.0])
_TNT_GROUPS = {
    "intermediate": ("Family", "Francis", "Horse", "Lighthouse", "M60", "Panther", "Playground", "Train"),
    "advanced": ("Auditorium", "Ballroom", "Courtroom", "Museum", "Palace", "Temple"),
}


@dataclass(frozen=True)
class Rig:
    """The cameras of one scene at the resolution they are rendered at.

    Attributes:
        extrinsics: [V, 4, 4] world → camera.
        intrinsics: [V, 3, 3] K of the ``height × width`` renders.
        height, width: render size (DTU: the raw ``1200 s × 1600 s`` grid).
    """

    extrinsics: np.ndarray
    intrinsics: np.ndarray
    height: int
    width: int

    @property
    def centres(self) -> np.ndarray:
        """[V, 3] camera centres (world)."""
        rot, t = self.extrinsics[:, :3, :3], self.extrinsics[:, :3, 3]
        return -np.einsum("vji,vj->vi", rot, t)


@dataclass(frozen=True)
class DTUCrop:
    """Sizes of the DTU training crop at scale ``s = width / 640``.

    Attributes:
        height, width: training image size ``H × W``.
        raw_height, raw_width: raw ground-truth size ``1200 s × 1600 s``.
        offset_xy: centre-crop offset (columns, rows) in the half-size grid.
    """

    height: int
    width: int
    raw_height: int
    raw_width: int
    offset_xy: tuple[int, int]

    @property
    def raw_slices(self) -> tuple[slice, slice]:
        """Rows and columns of the raw grid that become the training image."""
        ox, oy = self.offset_xy
        return slice(2 * oy, 2 * (oy + self.height), 2), slice(2 * ox, 2 * (ox + self.width), 2)


def dtu_crop(height: int, width: int) -> DTUCrop:
    """DTU sizes for ``H × W`` training images: ``H = 512 s``, ``W = 640 s``, integer raw and half sizes."""
    if width % 80 or height * 5 != width * 4:
        raise ValueError(
            f"DTU layouts need H x W = 512s x 640s with W a multiple of 80 (so that the 1600s x "
            f"1200s raw and 800s x 600s half-size grids have integer sizes), got "
            f"{height} x {width}"
        )
    half_w, half_h = width * 5 // 4, width * 15 // 16
    return DTUCrop(height, width, 2 * half_h, 2 * half_w, ((half_w - width) // 2, (half_h - height) // 2))


def check_style(fmt: str, style: str) -> None:
    """ValueError unless ``style`` is one of :data:`STYLES` and available for ``fmt``."""
    if style not in STYLES or (style != "default" and fmt != "blendedmvs"):
        raise ValueError(
            f"unknown scene style {style!r} for format {fmt!r}; expected one of "
            f"{', '.join(STYLES)} (styles other than default: blendedmvs only)"
        )


def _world_extrinsics(ext_table_mm: np.ndarray, world_from_table: np.ndarray, unit: float) -> np.ndarray:
    """Extrinsics built in the table frame (mm) → world frame (scene units): ``D · E · (T · D)^-1``."""
    d = np.diag([unit, unit, unit, 1.0])
    return d @ ext_table_mm @ np.linalg.inv(world_from_table @ d)


def _rng(fmt: str, seed: int, *index: int) -> np.random.Generator:
    return np.random.default_rng([seed, _STREAMS[fmt], *index])


def _dtu_rig(seed: int, views: int, crop: DTUCrop) -> tuple[Rig, np.ndarray, np.ndarray]:
    """DTU's rig, shared by all scans: a spherical cap of cameras ~650 mm from the object, looking at it.

    Returns:
        the raw-resolution rig, the crop intrinsics [V, 3, 3], and world_from_table [4, 4].
    """
    rng = _rng("dtu", seed)
    world = random_world_from_table(rng, unit=1.0)
    az, el = rng.uniform(0, 2 * np.pi), np.deg2rad(50.0)
    axis = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    target = np.array([0.0, 0.0, 40.0]) + rng.uniform(-5, 5, 3)
    dirs = cap_directions(views, axis, np.deg2rad(25.0))
    centres = camera_centres(target, dirs, rng.uniform(620, 680, views))
    ext = look_at(centres, target, np.array([0.0, 0.0, 1.0]), roll=np.deg2rad(rng.uniform(-2, 2, views)))
    s = crop.width / 640
    fx = 1446.0 * s * rng.uniform(0.995, 1.005, views)  # DTU: fx ≈ 2892 px at 1600 x 1200
    k_crop = pinhole(
        fx,
        fx * rng.uniform(0.998, 1.002, views),
        crop.width * rng.uniform(0.5, 0.54, views),
        crop.height * rng.uniform(0.48, 0.52, views),
    )
    k_raw = raw_from_crop(k_crop, crop.offset_xy)
    return Rig(_world_extrinsics(ext, world, 1.0), k_raw, crop.raw_height, crop.raw_width), k_crop, world


def _orbit_rig(
    rng: np.random.Generator,
    views: int,
    height: int,
    width: int,
    world: np.ndarray,
    unit: float,
    elevation_deg: tuple[float, float],
    radius_mm: tuple[float, float],
    focal: tuple[float, float],
    arc_deg: float = 360.0,
) -> Rig:
    """Object-centred ring (or arc) of cameras (BlendedMVS, Tanks and Temples), focal length as a multiple
    of W."""
    target = np.array([0.0, 0.0, 40.0]) + rng.uniform(-10, 10, 3)
    dirs = orbit_directions(
        views, np.deg2rad(rng.uniform(*elevation_deg, views)), rng.uniform(0, 2 * np.pi), np.deg2rad(arc_deg)
    )
    centres = camera_centres(target, dirs, rng.uniform(*radius_mm, views))
    ext = look_at(centres, target, np.array([0.0, 0.0, 1.0]), roll=np.deg2rad(rng.uniform(-3, 3, views)))
    fx = width * rng.uniform(*focal) * rng.uniform(0.995, 1.005, views)
    k = pinhole(fx, fx, width * rng.uniform(0.48, 0.52, views), height * rng.uniform(0.48, 0.52, views))
    return Rig(_world_extrinsics(ext, world, unit), k, height, width)


def synthetic_scene(
    fmt: str, seed: int, index: int, views: int, height: int, width: int, style: str = "default"
) -> tuple[Scene, Rig]:
    """The scene and rig that :func:`generate` uses for scene ``index`` (0-based; DTU scan ``index + 1``).

    The rig is at render resolution: for ``dtu``/``dtu_test`` the raw ``1600 s × 1200 s`` cameras, i.e. the
    ``dtu_test`` cameras; otherwise the image cameras. ``style``: one of :data:`STYLES`.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    check_style(fmt, style)
    if views < 2 or height < 1 or width < 1:
        raise ValueError(
            f"need at least 2 views and a positive image size, got {views} views, {height} x {width}"
        )
    rng = _rng(fmt, seed, index + 1)
    if fmt in ("dtu", "dtu_test"):
        crop = dtu_crop(height, width)
        rig, k_crop, world = _dtu_rig(seed, views, crop)
        footprint_mm = 650.0 / k_crop[:, 0, 0].min()
        return make_scene(rng, world, 1.0, texture_wavelength_mm=3 * footprint_mm), rig
    unit = float(np.exp(rng.uniform(np.log(1e-3), np.log(1e-2)))) if fmt == "blendedmvs" else 1e-3
    world = random_world_from_table(rng, unit)
    if style == "easy":
        rig = _orbit_rig(
            rng, views, height, width, world, unit, (40, 60), (600, 700), (1.6, 2.0), arc_deg=60.0
        )
    elif fmt == "blendedmvs":
        rig = _orbit_rig(rng, views, height, width, world, unit, (15, 45), (380, 550), (1.0, 1.4))
    else:
        rig = _orbit_rig(rng, views, height, width, world, unit, (10, 35), (420, 650), (0.8, 1.1))
    footprint_mm = 650.0 / rig.intrinsics[:, 0, 0].min()
    return make_scene(
        rng,
        world,
        unit,
        3 * footprint_mm,
        ground_half_size=450.0,
        style=EASY if style == "easy" else SceneStyle(),
    ), rig


def _scene_pairs(scene: Scene, rig: Rig, depths: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """[V, V] view-selection scores of one scene from its rendered depth maps."""
    pts = sample_surface(scene, rng, count=PAIR_SAMPLES)
    vis = visibility(pts, rig.extrinsics, rig.intrinsics, depths)
    return pair_scores(pts, vis, rig.centres)


def _depth_range(depth: np.ndarray, path: Path) -> tuple[float, float]:
    """A view's [min, max] depth padded by 2 % of its span (BlendedMVS / TnT cameras give per-view ranges)."""
    valid = depth[depth > 0]
    if valid.size == 0:
        raise RuntimeError(f"{path}: the synthetic camera sees nothing; use another seed or more views")
    lo, hi = float(valid.min()), float(valid.max())
    pad = 0.02 * (hi - lo) + 1e-6 * hi
    return lo - pad, hi + pad


def _progress(fmt: str, total: int, enabled: bool) -> tqdm:
    return tqdm(total=total, desc=f"synthetic {fmt}", unit="view", disable=not enabled, leave=False)


def _generate_dtu(
    out: Path, fmt: str, scenes: int, views: int, height: int, width: int, seed: int, progress: bool
) -> list[Path]:
    crop = dtu_crop(height, width)
    paths = []
    total_scores = np.zeros((views, views))
    with _progress(fmt, scenes * views, progress) as bar:
        for index in range(scenes):
            scan = index + 1
            scene, rig = synthetic_scene(fmt, seed, index, views, height, width)
            lights = light_directions(scene, _DTU_LIGHTS_AZ, _DTU_LIGHTS_EL)
            renderer = Renderer(scene)
            depths = np.zeros((views, rig.height, rig.width), np.float32)
            for v in range(views):
                hits = renderer.cast(rig.extrinsics[v], rig.intrinsics[v], rig.height, rig.width)
                depths[v] = hits.depth
                if fmt == "dtu":
                    _write_dtu_train_view(out, scan, v, scene, hits, crop, lights)
                else:
                    _write_dtu_test_view(out, scan, v, scene, hits, rig, lights[DTU_TEST_LIGHT])
                bar.update()
            scores = _scene_pairs(scene, rig, depths, _rng(fmt, seed, scan, 1))
            if fmt == "dtu":
                total_scores += scores
                paths.append(out / "Rectified" / f"scan{scan}_train")
            else:
                write_pair(out / f"scan{scan}" / "pair.txt", select_pairs(scores, NUM_NEIGHBOURS))
                pts = stl_points(
                    scene, _rng(fmt, seed, scan, 2), 0.2 * 640 / width, rig.extrinsics, rig.intrinsics, depths
                )
                write_dtu_eval_gt(out, scan, pts, scene.plane)
                paths.append(out / f"scan{scan}")
    if fmt == "dtu":
        # DTU's one Cameras/ folder serves every scan: one camera set, one selection summed over the scans.
        rig, k_crop, _ = _dtu_rig(seed, views, crop)
        k_file = scale_intrinsics(k_crop, 0.25)  # training cams are given for the quarter-size W/4 x H/4 maps
        for v in range(views):
            write_cam(
                out / "Cameras" / "train" / f"{v:08d}_cam.txt",
                Camera(rig.extrinsics[v], k_file[v], DTU_DEPTH_MIN, DTU_DEPTH_INTERVAL),
            )
        write_pair(out / "Cameras" / "pair.txt", select_pairs(total_scores, NUM_NEIGHBOURS))
    return paths


def _write_dtu_train_view(
    out: Path, scan: int, v: int, scene: Scene, hits: Hits, crop: DTUCrop, lights: np.ndarray
) -> None:
    images = shade(scene, hits.crop(*crop.raw_slices), lights)
    for light, image in enumerate(images):
        write_image(out / "Rectified" / f"scan{scan}_train" / f"rect_{v + 1:03d}_{light}_r5000.png", image)
    folder = out / "Depths_raw" / f"scan{scan}"
    write_pfm(folder / f"depth_map_{v:04d}.pfm", hits.depth)
    write_image(folder / f"depth_visual_{v:04d}.png", np.where(hits.depth > 0, 255, 0).astype(np.uint8))


def _write_dtu_test_view(
    out: Path, scan: int, v: int, scene: Scene, hits: Hits, rig: Rig, light: np.ndarray
) -> None:
    folder = out / f"scan{scan}"
    write_image(folder / "images" / f"{v:08d}.jpg", shade(scene, hits, light[None])[0])
    depth_max = DTU_DEPTH_MIN + DTU_NUM_DEPTH * DTU_DEPTH_INTERVAL
    camera = Camera(
        rig.extrinsics[v], rig.intrinsics[v], DTU_DEPTH_MIN, DTU_DEPTH_INTERVAL, DTU_NUM_DEPTH, depth_max
    )
    write_cam(folder / "cams" / f"{v:08d}_cam.txt", camera)


def scene_name(fmt: str, seed: int, index: int) -> tuple[str, ...]:
    """Folder parts of scene ``index``: a 24-hex-digit id (BlendedMVS) or ``(group, name)`` (TnT)."""
    if fmt == "blendedmvs":
        return (_rng(fmt, seed, index + 1, 9).bytes(12).hex(),)
    group = ("intermediate", "advanced")[index % 2]
    names = _TNT_GROUPS[group]
    k = index // 2
    return group, names[k % len(names)] + (str(k // len(names) + 1) if k >= len(names) else "")


def _generate_orbit(
    out: Path,
    fmt: str,
    scenes: int,
    views: int,
    height: int,
    width: int,
    seed: int,
    progress: bool,
    style: str,
) -> list[Path]:
    paths = []
    with _progress(fmt, scenes * views, progress) as bar:
        for index in range(scenes):
            scene, rig = synthetic_scene(fmt, seed, index, views, height, width, style)
            folder = out.joinpath(*scene_name(fmt, seed, index))
            rng = _rng(fmt, seed, index + 1, 1)
            light = light_directions(scene, rng.uniform(0, 360, 1), rng.uniform(50, 80, 1))
            renderer = Renderer(scene)
            depths = np.zeros((views, rig.height, rig.width), np.float32)
            for v in range(views):
                hits = renderer.cast(rig.extrinsics[v], rig.intrinsics[v], rig.height, rig.width)
                depths[v] = hits.depth
                image = shade(scene, hits, light)[0]
                if fmt == "blendedmvs":
                    cam_path = folder / "cams" / f"{v:08d}_cam.txt"
                    lo, hi = _depth_range(hits.depth, cam_path)
                    interval = (hi - lo) / BLENDEDMVS_NUM_DEPTH
                    write_image(folder / "blended_images" / f"{v:08d}.jpg", image)
                    write_pfm(folder / "rendered_depth_maps" / f"{v:08d}.pfm", hits.depth)
                    camera = Camera(
                        rig.extrinsics[v], rig.intrinsics[v], lo, interval, BLENDEDMVS_NUM_DEPTH, hi
                    )
                else:
                    cam_path = folder / "cams_1" / f"{v:08d}_cam.txt"
                    lo, hi = _depth_range(hits.depth, cam_path)
                    write_image(folder / "images" / f"{v:08d}.jpg", image)
                    camera = Camera(rig.extrinsics[v], rig.intrinsics[v], lo, depth_max=hi)
                write_cam(cam_path, camera)
                bar.update()
            pairs = select_pairs(_scene_pairs(scene, rig, depths, rng), NUM_NEIGHBOURS)
            write_pair(folder / ("cams" if fmt == "blendedmvs" else "") / "pair.txt", pairs)
            paths.append(folder)
    if fmt == "blendedmvs":
        names = [p.name for p in paths]
        num_val = 0 if len(names) < 2 else max(1, round(len(names) / 8))
        _write_list(out / "training_list.txt", names[: len(names) - num_val])
        _write_list(out / "validation_list.txt", names[len(names) - num_val :])
    return paths


def _write_list(path: Path, names: Iterable[str]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text("".join(f"{n}\n" for n in names))


def generate(
    fmt: str,
    out: str | os.PathLike,
    scenes: int = 2,
    views: int = 16,
    height: int = 128,
    width: int = 160,
    seed: int = 0,
    progress: bool = True,
    style: str = "default",
) -> list[Path]:
    """Write a synthetic dataset in one of the real layouts.

    Args:
        fmt: ``dtu`` (training layout), ``dtu_test`` (test layout plus the DTU evaluation ground truth),
            ``blendedmvs`` or ``tnt``.
        out: dataset root (created; existing files are replaced).
        scenes: number of scenes (DTU scans 1..N).
        views: views per scene.
        height, width: image size (DTU: the training image size ``512 s × 640 s``; the test layout and raw
            depth maps are ``1200 s × 1600 s``).
        seed: fixes every file.
        progress: show a progress bar.
        style: scene style, one of :data:`STYLES` (``easy``: BlendedMVS layout only).

    Returns:
        One folder per scene: ``Rectified/scan{n}_train`` (dtu), ``scan{n}`` (dtu_test), ``{scene id}``
        (blendedmvs), ``{intermediate|advanced}/{name}`` (tnt).
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    if scenes < 1:
        raise ValueError(f"need at least one scene, got {scenes}")
    check_style(fmt, style)
    out = Path(out)
    if fmt in ("dtu", "dtu_test"):
        return _generate_dtu(out, fmt, scenes, views, height, width, seed, progress)
    return _generate_orbit(out, fmt, scenes, views, height, width, seed, progress, style)
