"""One scene's inference outputs (what ``gcmvs.test`` writes) and their fusion into a point cloud.

Scene folder layout (all maps of a scene share one size, the network-input size)::

    depth_est/{v:08d}.pfm      float32 depth, 0 = none
    confidence/{v:08d}.pfm     confidence of the same pixels (any scale: probabilities or their products)
    cams/{v:08d}_cam.txt       MVSNet camera, K at that size
    images/{v:08d}.jpg         the network-input image (colours of the points)
    pair.txt                   every reference view and its sources

``normal`` and ``dynamic``: every view of ``pair.txt`` is a reference; all its listed sources are checked (the
reference fusions ignore the inference's view count). ``fusibile``: every view ``pair.txt`` names is a
reference, checked against all the others (:mod:`gcmvs.fusion.fusibile`); each needs all four files.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable, Iterable, Iterator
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
from gcmvs.fusion.fusibile import FUSIBILE_DEFAULTS, fusibile_scene, fusibile_view
from gcmvs.fusion.normal import NORMAL_DEFAULTS, normal_filter
from gcmvs.fusion.ply import write_ply
from gcmvs.fusion.reproject import Reprojection, pixel_points, prepare_sources, reproject_through

__all__ = ["METHODS", "FusedCloud", "SceneFiles", "fuse_scene", "fusion_params", "scene_files"]

METHODS = ("normal", "dynamic", "fusibile")
PathLike = str | os.PathLike
#: Pixel-source pairs per band on the CPU: cache-sized temporaries, ~2x faster than one pass.
_CPU_BAND = 2**19
#: Pixel-view pairs per band of fusibile (about 32 bytes each in float32): on the CPU about the fastest band
#: of a 49-view 864×1152 scan (2**18 to 2**21 within 10 %), on CUDA large enough to fill the device.
_FUSIBILE_BAND = {"cpu": 2**19, "cuda": 2**23}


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

    def require_all(self, method: str) -> None:
        """Check that every view has its confidence and image too (fusions that use every view fully).

        Raises:
            FileNotFoundError: naming the first missing file.
        """
        for v in self.views:
            for path in (self.confidence(v), self.image(v)):
                if not path.is_file():
                    raise FileNotFoundError(
                        f"{path}: missing; {method} fusion needs every view of "
                        f"{self.folder / 'pair.txt'} with its confidence and image"
                    )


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
        raise MVSFormatError.at(
            path,
            f"{what} is {shape[1]}x{shape[0]}, but the scene's depth maps are "
            f"{want[1]}x{want[0]} (width x height); all maps and images of a scene "
            f"must share the network-input size",
        )


def _read_confidence(path: Path, size: tuple[int, int]) -> np.ndarray:
    """A ``[H, W]`` float32 confidence map, checked: single channel, finite, of the scene's size."""
    conf = read_pfm(path)
    if conf.ndim != 2:
        raise MVSFormatError.at(path, "expected a single-channel confidence map ('Pf')")
    _check_size(path, conf.shape, size, "the confidence map")
    if not np.isfinite(conf).all():
        raise MVSFormatError.at(path, f"{int((~np.isfinite(conf)).sum())} non-finite confidence values")
    return conf


def _read_image(path: Path, size: tuple[int, int]) -> np.ndarray:
    """A ``[H, W, 3]`` uint8 RGB image of the scene's size."""
    image = read_image(path)
    _check_size(path, image.shape, size, "the image")
    return image


@dataclass(frozen=True)
class FusedCloud:
    """A scene's fused points.

    Attributes:
        points: ``[P, 3]`` float32 world coordinates.
        colours: ``[P, 3]`` uint8 RGB (the reference image at each kept pixel; fusibile: averaged with the
            consistent views).
        kept: reference view id → number of points it contributed, in pair.txt order (fusibile: by id).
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
    ``dist_base``, ``rel_base`` (:func:`~gcmvs.fusion.dynamic.dynamic_filter`); ``fusibile`` takes
    ``dataset`` (picking :data:`~gcmvs.fusion.fusibile.FUSIBILE_DEFAULTS`), ``prob_threshold``,
    ``disp_thresh``, ``num_consistent``, ``normal_thresh``, ``depth_min``, ``depth_max``
    (:func:`~gcmvs.fusion.fusibile.fusibile_view`). ``None`` values mean "default".
    """
    params = {k: v for k, v in params.items() if v is not None}
    if method == "normal":
        filt, defaults = normal_filter, dict(NORMAL_DEFAULTS)
    elif method in ("dynamic", "fusibile"):
        dataset = params.pop("dataset", "dtu")
        filt, per_dataset = (
            (dynamic_filter, DYNAMIC_DEFAULTS) if method == "dynamic" else (fusibile_view, FUSIBILE_DEFAULTS)
        )
        if dataset not in per_dataset:
            raise ValueError(
                f"{method} fusion: unknown dataset {dataset!r}; expected one of {', '.join(per_dataset)}"
            )
        defaults = dict(per_dataset[dataset])
    else:
        raise ValueError(
            f"unknown fusion method {method!r}; expected one of {', '.join(METHODS)} "
            f"(gipuma: gcmvs.fusion.gipuma.gipuma_fuse)"
        )
    if filt is fusibile_view:  # its thresholds, and the probability filter applied before it
        accepted = list(defaults)
    else:
        accepted = [p.name for p in inspect.signature(filt).parameters.values() if p.kind == p.KEYWORD_ONLY]
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise TypeError(
            f"{method} fusion: unknown parameter(s) {', '.join(unknown)}; accepted: {', '.join(accepted)}"
        )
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


def _fuse_view(
    scene: _Scene, ref: int, filt: Callable, kwargs: dict, band: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """Points ``[P, 3]`` float32 and colours ``[P, 3]`` uint8 of one reference view.

    Only the pixels with depth and above the photometric threshold are reprojected (the filters keep no
    others), ``band`` of them at a time (None: all at once).
    """
    files, depths = scene.files, scene.depths
    size = tuple(depths.shape[1:])
    conf = _read_confidence(files.confidence(ref), size)
    image = _read_image(files.image(ref), size)

    i = scene.row[ref]
    src = torch.tensor([scene.row[s] for s, _ in files.pairs[ref]], dtype=torch.long, device=depths.device)
    K, E = scene.K[i : i + 1], scene.E[i : i + 1]
    depth = depths[i].reshape(1, -1)
    confidence = torch.from_numpy(conf).to(depths).reshape(1, -1)
    index = torch.nonzero((depth[0] > 0) & (confidence[0] > kwargs[_PHOTO_PARAM[filt]])).squeeze(1)
    dtype = torch.promote_types(depths.dtype, torch.float32)
    # the sources' constants once for all bands (none: nothing to reproject through)
    srcs = (
        prepare_sources(K, E, depths[src][None], scene.K[src][None], scene.E[src][None], dtype)
        if len(src)
        else None
    )
    kept, fused = [], []
    step = band or max(1, len(index))
    for start in range(0, len(index), step):
        idx = index[start : start + step]
        d = depth[:, idx].to(dtype)
        if srcs is None:
            rp = Reprojection(*(d.new_empty((1, 0, len(idx))),) * 3)
        else:
            rp = reproject_through(srcs, d, idx)
        keep, avg = filt(rp, d, confidence[:, idx], **kwargs)
        sel = keep[0].nonzero().squeeze(1)  # one nonzero for both selections
        kept.append(idx[sel])
        fused.append(avg[0, sel])
    kept_idx = torch.cat(kept) if kept else index
    xyz = pixel_points(kept_idx, torch.cat(fused) if fused else depth[0, :0], size[1], K[0], E[0])
    return xyz.float().cpu().numpy(), image.reshape(-1, 3).take(kept_idx.cpu().numpy(), axis=0)


@contextmanager
def _intra_op_threads(n: int):
    """Torch's intra-op threads set to ``n`` for the block (process-wide), restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _map_views(fuse: Callable, refs: list[int], cpu: bool, desc: str, progress: bool) -> Iterator:
    """``fuse(ref) for ref in refs``, in order; on the CPU one reference per torch thread, each op
    single-threaded (many small ops with a barrier each stall when the machine is busy)."""
    workers = torch.get_num_threads() if cpu else 1
    with _intra_op_threads(1) if cpu else nullcontext(), ThreadPoolExecutor(workers) as pool:
        yield from tqdm(pool.map(fuse, refs), desc, len(refs), unit="view", disable=not progress)


def _cloud(refs: list[int], results: Iterable[tuple[np.ndarray, np.ndarray]], capacity: int) -> FusedCloud:
    """The views' ``(points, colours)`` gathered as they come into one buffer of at most ``capacity`` points
    (pages never written cost no memory): no second copy of the cloud."""
    points, colours = np.empty((capacity, 3), np.float32), np.empty((capacity, 3), np.uint8)
    kept, n = {}, 0
    for ref, (p, c) in zip(refs, results, strict=True):
        points[n : n + len(p)], colours[n : n + len(p)] = p, c
        kept[ref], n = len(p), n + len(p)
    return FusedCloud(points[:n], colours[:n], kept)


def _fuse_fusibile(
    files: SceneFiles, dev: torch.device, dtype: torch.dtype, kwargs: dict, progress: bool
) -> FusedCloud:
    """Fusibile fusion of a scene (:mod:`gcmvs.fusion.fusibile`): every view read and held on the device
    (depth, confidence, cameras and image: ``V·H·W·(1 + 3)`` values of ``dtype``), then each fused against
    all the others."""
    files.require_all("fusibile")
    views = sorted(files.views)  # fusibile's order; the first view's K(0, 0) is f
    first = read_depth(files.depth(views[0]))
    size = first.shape
    depths, confidences = np.empty((2, len(views), *size), np.float32)  # filled in place: no second copy
    images = np.empty((len(views), *size, 3), np.uint8)
    for i, v in enumerate(views):
        depth = first if i == 0 else read_depth(files.depth(v))
        _check_size(files.depth(v), depth.shape, size, "the depth map")
        depths[i] = depth
        confidences[i] = _read_confidence(files.confidence(v), size)
        images[i] = _read_image(files.image(v), size)
    cams = [read_cam(files.cam(v)) for v in views]
    kwargs = dict(kwargs)
    scene = fusibile_scene(
        torch.from_numpy(depths).to(dev, dtype),
        torch.from_numpy(confidences),
        torch.from_numpy(images),
        torch.from_numpy(np.stack([c.intrinsic for c in cams])),
        torch.from_numpy(np.stack([c.extrinsic for c in cams])),
        prob_threshold=kwargs.pop("prob_threshold"),
        normal_thresh=kwargs.pop("normal_thresh"),
    )
    del depths, confidences, images, first
    cpu = dev.type == "cpu"
    band = _FUSIBILE_BAND["cpu" if cpu else "cuda"]

    def fuse(row: int) -> tuple[np.ndarray, np.ndarray]:
        _, points, colours = fusibile_view(scene, row, band=band, **kwargs)
        return points.float().cpu().numpy(), colours.cpu().numpy()

    results = _map_views(fuse, list(range(len(views))), cpu, "fusibile fusion", progress)
    return _cloud(views, results, len(views) * size[0] * size[1])


def fuse_scene(
    folder: PathLike,
    method: str = "normal",
    device: torch.device | str | None = None,
    *,
    dtype: torch.dtype = torch.float32,
    progress: bool = True,
    **params,
) -> FusedCloud:
    """Fuse one scene's depth maps into a point cloud.

    Args:
        folder: the scene folder (module docstring).
        method: ``"normal"``, ``"dynamic"`` or ``"fusibile"``.
        device: where to compute; ``None``: CUDA when available, else the CPU.
        dtype: working precision (float32 or float64).
        progress: show a progress bar over reference views.
        **params: the method's thresholds (:func:`fusion_params`), e.g. ``conf=0.03, thres_view=5``.

    Returns:
        :class:`FusedCloud`; points of all reference views in pair.txt order (fusibile: in id order).

    Every depth map of the scene is read (and checked) first and held on the device: ``V·H·W`` values (and
    fusibile holds the images too). On the CPU the reference views are fused in parallel, one per torch
    thread, each op single-threaded (torch's thread count is 1 during the call).
    """
    filt, kwargs = fusion_params(method, **params)
    files = scene_files(folder)
    dev = torch.device(device if device is not None else "cuda" if torch.cuda.is_available() else "cpu")
    if filt is fusibile_view:
        return _fuse_fusibile(files, dev, dtype, kwargs, progress)

    views = files.views
    cams = [read_cam(files.cam(v)) for v in views]
    maps = [read_depth(files.depth(v)) for v in views]
    for v, m in zip(views, maps, strict=True):
        _check_size(files.depth(v), m.shape, maps[0].shape, "the depth map")
    scene = _Scene(
        files,
        {v: i for i, v in enumerate(views)},
        torch.from_numpy(np.stack([c.intrinsic for c in cams])).to(dev),  # float64
        torch.from_numpy(np.stack([c.extrinsic for c in cams])).to(dev),
        torch.from_numpy(np.stack(maps)).to(dev, dtype),
    )
    del maps

    refs = list(files.pairs)
    h, w = scene.depths.shape[1:]
    cpu = dev.type == "cpu"
    band = max(1, _CPU_BAND // max(1, *(len(s) for s in files.pairs.values()))) if cpu else None

    def fuse(ref: int) -> tuple[np.ndarray, np.ndarray]:
        return _fuse_view(scene, ref, filt, kwargs, band)

    return _cloud(refs, _map_views(fuse, refs, cpu, f"{method} fusion", progress), len(refs) * h * w)
