"""One scene's inference outputs (what ``gcmvs.test`` writes) and their fusion into a point cloud.

Scene folder layout (all maps of a scene share one size, the network-input size)::

    depth_est/{v:08d}.pfm      float32 depth, 0 = none
    confidence/{v:08d}.pfm     confidence of the same pixels (any scale: probabilities or their products)
    cams/{v:08d}_cam.txt       MVSNet camera, K at that size
    images/{v:08d}.jpg         the network-input image (colours of the points)
    pair.txt                   every reference view and its sources

Every view of ``pair.txt`` is a reference; all its listed sources are checked (the reference fusions ignore
the inference's view count).
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from gcmvs.data.errors import MVSFormatError
from gcmvs.data.io import Pairs, read_cam, read_depth, read_image, read_pair, read_pfm
from gcmvs.fusion.dynamic import DYNAMIC_DEFAULTS, dynamic_filter
from gcmvs.fusion.normal import NORMAL_DEFAULTS, normal_filter
from gcmvs.fusion.ply import write_ply
from gcmvs.fusion.reproject import pixel_points, reproject_pixels

__all__ = ["METHODS", "FusedCloud", "SceneFiles", "fuse_scene", "fusion_params", "scene_files"]

METHODS = ("normal", "dynamic")
PathLike = str | os.PathLike
#: Pixel-source pairs per band on the CPU: cache-sized temporaries, ~2x faster than one pass.
_CPU_BAND = 2**19


@dataclass(frozen=True)
class SceneFiles:
    """The files of one scene folder (module docstring), checked to exist for every view ``pair.txt`` uses."""

    folder: Path
    pairs: Pairs

    def depth(self, v: int) -> Path:
        return self.folder / "depth_est" / f"{v:08d}.pfm"

    def confidence(self, v: int) -> Path:
        return self.folder / "confidence" / f"{v:08d}.pfm"

    def cam(self, v: int) -> Path:
        return self.folder / "cams" / f"{v:08d}_cam.txt"

    def image(self, v: int) -> Path:
        return self.folder / "images" / f"{v:08d}.jpg"

    @property
    def views(self) -> list[int]:
        """Every view id pair.txt names, references first, in file order."""
        ids = dict.fromkeys(self.pairs)
        for sources in self.pairs.values():
            ids.update(dict.fromkeys(s for s, _ in sources))
        return list(ids)


def scene_files(folder: PathLike) -> SceneFiles:
    """Read ``folder/pair.txt`` and check that each view it names has its files.

    References need all four files, views listed only as sources their depth map and camera.

    Raises:
        FileNotFoundError: naming the missing file and the pair.txt entry that needs it.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: scene folder not found")
    pair_path = folder / "pair.txt"
    if not pair_path.is_file():
        raise FileNotFoundError(f"{pair_path}: missing; a scene folder needs its view selection")
    files = SceneFiles(folder, read_pair(pair_path))
    if not files.pairs:
        raise MVSFormatError.at(pair_path, "lists no views")
    users = {}  # view -> a reference view that uses it
    for ref, sources in files.pairs.items():
        for v in (ref, *(s for s, _ in sources)):
            users.setdefault(v, ref)
    for v, ref in users.items():
        needed = (files.depth, files.cam) + ((files.confidence, files.image) if v in files.pairs else ())
        for path in (f(v) for f in needed):
            if not path.is_file():
                role = "a reference view" if v == ref else f"a source of reference view {ref}"
                raise FileNotFoundError(f"{path}: missing; view {v} is {role} in {pair_path}")
    return files


def _check_size(path: Path, shape: tuple[int, ...], want: tuple[int, int], what: str) -> None:
    if tuple(shape[:2]) != want:
        raise MVSFormatError.at(path, f"{what} is {shape[1]}x{shape[0]}, but the scene's depth maps are "
                                      f"{want[1]}x{want[0]} (width x height); all maps and images of a scene "
                                      f"must share the network-input size")


@dataclass(frozen=True)
class FusedCloud:
    """A scene's fused points.

    Attributes:
        points: ``[P, 3]`` float32 world coordinates.
        colours: ``[P, 3]`` uint8 RGB (the reference image at each kept pixel).
        kept: reference view id → number of points it contributed, in pair.txt order.
    """

    points: np.ndarray
    colours: np.ndarray
    kept: dict[int, int]

    def write(self, path: PathLike) -> None:
        """Write as binary little-endian PLY (:func:`~gcmvs.fusion.ply.write_ply`)."""
        write_ply(path, self.points, self.colours)


def fusion_params(method: str, **params) -> tuple[Callable, dict]:
    """The filter of ``method`` and its keyword arguments: the method's defaults updated by ``params``.

    ``normal`` takes ``conf``, ``thres_view``, ``pixel_thresh``, ``rel_thresh``
    (:func:`~gcmvs.fusion.normal.normal_filter`); ``dynamic`` takes ``dataset`` (``"dtu"`` or ``"tnt"``,
    picking :data:`~gcmvs.fusion.dynamic.DYNAMIC_DEFAULTS`), ``photo_threshold``, ``thres_view``,
    ``dist_base``, ``rel_base`` (:func:`~gcmvs.fusion.dynamic.dynamic_filter`). ``None`` values mean
    "default".
    """
    params = {k: v for k, v in params.items() if v is not None}
    if method == "normal":
        filt, defaults = normal_filter, dict(NORMAL_DEFAULTS)
    elif method == "dynamic":
        dataset = params.pop("dataset", "dtu")
        if dataset not in DYNAMIC_DEFAULTS:
            raise ValueError(f"dynamic fusion: unknown dataset {dataset!r}; expected one of "
                             f"{', '.join(DYNAMIC_DEFAULTS)}")
        filt, defaults = dynamic_filter, dict(DYNAMIC_DEFAULTS[dataset])
    else:
        raise ValueError(f"unknown fusion method {method!r}; expected one of {', '.join(METHODS)} "
                         f"(gipuma: gcmvs.fusion.gipuma.gipuma_fuse)")
    accepted = [p.name for p in inspect.signature(filt).parameters.values() if p.kind == p.KEYWORD_ONLY]
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise TypeError(f"{method} fusion: unknown parameter(s) {', '.join(unknown)}; accepted: "
                        f"{', '.join(accepted)}")
    return filt, {**defaults, **params}


#: The photometric threshold parameter of each filter: pixels below it are never kept, so not reprojected.
_PHOTO_PARAM = {normal_filter: "conf", dynamic_filter: "photo_threshold"}


@dataclass(frozen=True)
class _Scene:
    """What every reference view reads: cameras ``[V, 3, 3]`` / ``[V, 4, 4]`` float64 and depths ``[V, H, W]``
    on the device, views in the order of ``row``."""

    files: SceneFiles
    row: dict[int, int]
    K: torch.Tensor
    E: torch.Tensor
    depths: torch.Tensor


def _fuse_view(scene: _Scene, ref: int, filt: Callable, kwargs: dict, band: int | None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Points ``[P, 3]`` float32 and colours ``[P, 3]`` uint8 of one reference view.

    Only the pixels with depth and above the photometric threshold are reprojected (the filters keep no
    others), ``band`` of them at a time (None: all at once).
    """
    files, depths = scene.files, scene.depths
    size = tuple(depths.shape[1:])
    conf_path, image_path = files.confidence(ref), files.image(ref)
    conf = read_pfm(conf_path)
    if conf.ndim != 2:
        raise MVSFormatError.at(conf_path, "expected a single-channel confidence map ('Pf')")
    if not np.isfinite(conf).all():  # a NaN would silently drop its pixel (every comparison is False)
        raise MVSFormatError.at(conf_path, f"{int(np.count_nonzero(~np.isfinite(conf)))} non-finite "
                                           f"confidence value(s) (NaN/inf)")
    _check_size(conf_path, conf.shape, size, "the confidence map")
    image = read_image(image_path)
    _check_size(image_path, image.shape, size, "the image")

    i = scene.row[ref]
    src = torch.tensor([scene.row[s] for s, _ in files.pairs[ref]], dtype=torch.long, device=depths.device)
    ref_depth, src_depths = depths[i : i + 1], depths[src][None]
    K, E, src_K, src_E = scene.K[i : i + 1], scene.E[i : i + 1], scene.K[src][None], scene.E[src][None]
    depth = ref_depth.reshape(1, -1)
    confidence = torch.from_numpy(conf).to(depths).reshape(1, -1)
    index = torch.nonzero((depth[0] > 0) & (confidence[0] > kwargs[_PHOTO_PARAM[filt]])).squeeze(1)
    kept, fused = [], []
    step = band or max(1, len(index))
    for start in range(0, len(index), step):
        idx = index[start : start + step]
        rp = reproject_pixels(ref_depth, idx, K, E, src_depths, src_K, src_E)
        keep, avg = filt(rp, depth[:, idx], confidence[:, idx], **kwargs)
        kept.append(idx[keep[0]])
        fused.append(avg[0, keep[0]])
    kept_idx = torch.cat(kept) if kept else index
    xyz = pixel_points(kept_idx, torch.cat(fused) if fused else depth[0, :0], size[1], K[0], E[0])
    return xyz.float().cpu().numpy(), image.reshape(-1, 3)[kept_idx.cpu().numpy()]


@contextmanager
def _intra_op_threads(n: int):
    """Torch's intra-op threads set to ``n`` for the block (process-wide), restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def fuse_scene(folder: PathLike, method: str = "normal", device: torch.device | str | None = None, *,
               dtype: torch.dtype = torch.float32, progress: bool = True, **params) -> FusedCloud:
    """Fuse one scene's depth maps into a point cloud.

    Args:
        folder: the scene folder (module docstring).
        method: ``"normal"`` or ``"dynamic"``.
        device: where to compute; ``None``: CUDA when available, else the CPU.
        dtype: working precision (float32 or float64).
        progress: show a progress bar over reference views.
        **params: the method's thresholds (:func:`fusion_params`), e.g. ``conf=0.03, thres_view=5``.

    Returns:
        :class:`FusedCloud`; points of all reference views in pair.txt order.

    Every depth map of the scene is read (and checked) first and held on the device: ``V·H·W`` values. On the
    CPU the reference views are fused in parallel, one per torch thread, each op single-threaded (torch's
    thread count is 1 during the call): many small ops with a barrier each stall when the machine is busy.
    """
    filt, kwargs = fusion_params(method, **params)
    files = scene_files(folder)
    dev = torch.device(device if device is not None else "cuda" if torch.cuda.is_available() else "cpu")

    views = files.views
    cams = [read_cam(files.cam(v)) for v in views]
    maps = [read_depth(files.depth(v)) for v in views]
    for v, m in zip(views, maps, strict=True):
        _check_size(files.depth(v), m.shape, maps[0].shape, "the depth map")
    scene = _Scene(files, {v: i for i, v in enumerate(views)},
                   torch.from_numpy(np.stack([c.intrinsic for c in cams])).to(dev),  # float64
                   torch.from_numpy(np.stack([c.extrinsic for c in cams])).to(dev),
                   torch.from_numpy(np.stack(maps)).to(dev, dtype))
    del maps

    refs = list(files.pairs)
    cpu = dev.type == "cpu"
    band = max(1, _CPU_BAND // max(1, *(len(s) for s in files.pairs.values()))) if cpu else None

    def fuse(ref: int) -> tuple[np.ndarray, np.ndarray]:
        return _fuse_view(scene, ref, filt, kwargs, band)

    results = []
    workers = torch.get_num_threads() if cpu else 1
    with _intra_op_threads(1) if cpu else nullcontext(), ThreadPoolExecutor(workers) as pool:
        for result in tqdm(pool.map(fuse, refs), f"{method} fusion", len(refs), unit="view",
                           disable=not progress):
            results.append(result)
    points = [p for p, _ in results]
    return FusedCloud(np.concatenate(points).reshape(-1, 3), np.concatenate([c for _, c in results]),
                      {ref: len(p) for ref, p in zip(refs, points, strict=True)})
