"""Synthetic datasets generated once into a cache folder, safely under concurrency (DDP ranks, sweep jobs).

:func:`ensure_synthetic` returns the folder of a complete dataset for given generator settings, generating it
when needed. A dataset is complete when its marker file (written last) holds exactly those settings and the
generator version. Generation runs in a hidden partial folder unique to the process
(:func:`gcmvs.atomic.atomic_folder`), which is renamed into place once the marker is written, so a
half-written dataset is never visible under the final name; an exclusive ``fcntl.flock`` on a lock file
beside it serialises processes that start at once (the later ones wait and then reuse the result), and the
kernel releases the lock of a killed process, whose leftover partial folder the next caller removes.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import shutil
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

from gcmvs.atomic import atomic_folder, atomic_write, partial_folders
from gcmvs.data.synthetic import FORMATS, GENERATOR_VERSION, generate
from gcmvs.data.synthetic.layouts import check_style

__all__ = ["MARKER", "ensure_synthetic", "prepare_synthetic", "synthetic_name", "synthetic_settings"]

MARKER = ".complete"
_log = logging.getLogger(__name__)

PathLike = str | os.PathLike


def synthetic_settings(
    fmt: str, scenes: int, views: int, height: int, width: int, seed: int, style: str = "default"
) -> dict:
    """What the completion marker records: the :func:`~gcmvs.data.synthetic.generate` settings and version
    (``style`` only when not the default, so that markers written before styles existed still match)."""
    settings = {
        "fmt": fmt,
        "scenes": int(scenes),
        "views": int(views),
        "height": int(height),
        "width": int(width),
        "seed": int(seed),
        "generator_version": GENERATOR_VERSION,
    }
    return settings if style == "default" else {**settings, "style": style}


def synthetic_name(
    fmt: str, scenes: int, views: int, height: int, width: int, seed: int, style: str = "default"
) -> str:
    """Folder name from the settings and the generator version, e.g. ``dtu_s3_v16_128x160_seed0_g1``
    (a non-default style is appended: ``..._g1_easy``)."""
    name = f"{fmt}_s{scenes}_v{views}_{height}x{width}_seed{seed}_g{GENERATOR_VERSION}"
    return name if style == "default" else f"{name}_{style}"


def _is_complete(folder: Path, settings: dict) -> bool:
    try:
        return json.loads((folder / MARKER).read_text()) == settings
    except (OSError, ValueError):
        return False


@contextmanager
def _locked(lock_path: Path) -> Iterator[None]:
    with open(lock_path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)  # released on close, or by the kernel when the process dies
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def ensure_synthetic(
    cache_dir: PathLike,
    fmt: str,
    scenes: int,
    views: int,
    height: int,
    width: int,
    seed: int = 0,
    *,
    style: str = "default",
    name: str | None = None,
    progress: bool = False,
    log: Callable[[str], object] | None = None,
) -> Path:
    """The folder of a complete synthetic dataset with these settings under ``cache_dir`` (generated once).

    Args:
        cache_dir: parent folder (created).
        fmt, scenes, views, height, width, seed, style: as :func:`gcmvs.data.synthetic.generate`.
        name: folder name; default :func:`synthetic_name` of the settings (so that other settings never
            share a folder). A folder of that name with other settings or without a marker is replaced.
        progress: show the generator's progress bar.
        log: called with one line when a dataset is reused or generated (default: this module's logger).

    Returns:
        ``cache_dir / name``, holding the dataset and its marker.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown synthetic format {fmt!r}; expected one of {', '.join(FORMATS)}")
    say = log or _log.info
    cache_dir = Path(cache_dir)
    check_style(fmt, style)
    settings = synthetic_settings(fmt, scenes, views, height, width, seed, style)
    name = name or synthetic_name(fmt, scenes, views, height, width, seed, style)
    folder = cache_dir / name
    # Fast path without the lock (works on read-only caches): complete, and nothing left to clean up.
    if _is_complete(folder, settings) and not partial_folders(folder):
        say(f"{name}: reusing {folder}")
        return folder
    cache_dir.mkdir(parents=True, exist_ok=True)
    with _locked(cache_dir / f".{name}.lock"):
        # Holding the lock, no other process is generating this name: any partial folder is stale.
        for stale in partial_folders(folder):
            shutil.rmtree(stale, ignore_errors=True)
        if _is_complete(folder, settings):  # another process finished it while this one waited
            say(f"{name}: reusing {folder}")
            return folder
        start = time.perf_counter()
        # an existing folder here is incomplete, or holds other settings under an explicit name: replaced
        with atomic_folder(folder) as partial:
            generate(
                fmt,
                partial,
                scenes=scenes,
                views=views,
                height=height,
                width=width,
                seed=seed,
                progress=progress,
                style=style,
            )
            atomic_write(partial / MARKER, json.dumps(settings, sort_keys=True).encode())  # last: complete
        say(f"{name}: generated {folder} in {time.perf_counter() - start:.1f} s")
    return folder


def prepare_synthetic(
    cache_dir: PathLike,
    specs: Mapping[str, Mapping],
    seed: int = 0,
    *,
    progress: bool = False,
    log: Callable[[str], object] | None = None,
) -> dict[str, Path]:
    """Ensure several named datasets (e.g. the demo's): ``{name: generate() settings without out/seed}``.

    Each is :func:`ensure_synthetic` with ``name`` set, so it lives in ``cache_dir / name``; the marker is the
    demo's former one (same file name, same settings), so datasets it wrote are reused.

    Returns:
        ``{name: dataset folder}``.
    """
    return {
        name: ensure_synthetic(cache_dir, seed=seed, name=name, progress=progress, log=log, **spec)
        for name, spec in specs.items()
    }
