"""Atomic outputs: every file and folder gcmvs writes appears complete or not at all.

A file is written under a temporary name in its own folder, ``.{name}.{random}.tmp``, then moved onto its
name with :func:`os.replace` (atomic within one file system); a folder is built as
``.{name}.partial-{pid}-{random}`` and renamed into place. A killed writer leaves at most such a hidden
temporary, never a truncated output, and readers see the old content or the complete new one. Plain
standard library: any layer may use it.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_folder", "atomic_path", "atomic_write", "partial_folders", "write_json"]

PathLike = str | os.PathLike


@contextmanager
def atomic_path(path: PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path beside ``path`` for the body to write; once the body succeeded it replaces
    ``path``, otherwise it is removed. Parent folders are created.

    The temporary is ``.{name}.{random}{suffix}``: a writer that picks its format from the file name and
    cannot be told it (open3d) passes the target's suffix; others are told (``savefig(..., format="png")``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}{suffix}")  # same folder: os.replace stays atomic
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write(path: PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see either the old file or the complete new one."""
    with atomic_path(path) as tmp, open(tmp, "xb") as f:  # "xb" honours the umask (mkstemp: 0600)
        f.write(data)


def write_json(path: PathLike, payload: Mapping) -> None:
    """Replace ``path`` atomically with ``payload`` as indented JSON (sorted keys; non-JSON values as
    ``str``)."""
    atomic_write(path, (json.dumps(payload, indent=2, sort_keys=True, default=str) + "\n").encode())


def partial_folders(path: PathLike) -> list[Path]:
    """Leftover build folders of :func:`atomic_folder` for ``path``: a killed builder's
    ``.{name}.partial-*`` (and the older ``.{name}.partial``)."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    prefix = f".{path.name}.partial"
    return [p for p in path.parent.iterdir() if p.name == prefix or p.name.startswith(prefix + "-")]


@contextmanager
def atomic_folder(path: PathLike) -> Iterator[Path]:
    """Yield a new empty hidden folder beside ``path`` for the body to fill; once the body succeeded it
    replaces ``path`` (an existing folder there is moved aside, then deleted), otherwise it is deleted.

    Two builders of one folder must not run at once (serialise them, e.g. with a lock); leftovers of a killed
    one are :func:`partial_folders`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    partial.mkdir()
    try:
        yield partial
        if path.exists():
            old = path.with_name(f".{path.name}.partial-old-{uuid.uuid4().hex[:8]}")
            os.rename(path, old)
            shutil.rmtree(old, ignore_errors=True)
        os.rename(partial, path)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
