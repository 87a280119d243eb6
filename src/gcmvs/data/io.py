"""Readers and writers for the MVSNet family of file formats: PFM, ``cam.txt``, ``pair.txt``, images, and the
points of PLY clouds.

Readers validate what they read and raise :class:`MVSFormatError` naming the file, the line when known and
what was expected; a missing file raises the usual :class:`FileNotFoundError`. Writers replace their target
atomically (:func:`gcmvs.atomic.atomic_write`), create missing parent folders, and
raise :class:`ValueError` naming the target for data they cannot write.
"""

from __future__ import annotations

import math
import os
import re
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from gcmvs.atomic import atomic_write
from gcmvs.data.errors import MVSFormatError

__all__ = [
    "EVAL_NUM_DEPTH",
    "Camera",
    "MVSFormatError",
    "PlyElement",
    "PlyHeader",
    "check_pair_views",
    "read_cam",
    "read_depth",
    "read_gray",
    "read_image",
    "read_pair",
    "read_pfm",
    "read_ply_header",
    "read_ply_points",
    "write_cam",
    "write_image",
    "write_pair",
    "write_pfm",
]

PathLike = str | os.PathLike

# Tolerances for "this number is exactly 0 or 1 in the file" (files print 6 to 17 significant digits) and for
# the orthonormality of the extrinsic rotation (catches transposed, scaled or garbled matrices, not rounding).
#: BlendedMVS evaluation (Darmon et al.): depth errors in intervals of (depth_max − depth_min) / 128 of the
#: cam file, whatever the network's plane count (training metrics and ``gcmvs.evaluate blendedmvs`` alike).
EVAL_NUM_DEPTH = 128
_EXACT_ATOL = 1e-6
_ROTATION_ATOL = 1e-3


# --- helpers
def _read_bytes(path: PathLike) -> bytes:
    data = Path(path).read_bytes()
    if not data:
        raise MVSFormatError.at(path, "empty file")
    return data


def _numbered_lines(path: PathLike) -> list[tuple[int, str]]:
    """Non-blank lines of a text file as ``(1-based line number, stripped text)``."""
    try:
        text = _read_bytes(path).decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise MVSFormatError.at(path, f"not a text file (byte {err.start} is not UTF-8)") from None
    lines = [(i, s.strip()) for i, s in enumerate(text.splitlines(), start=1) if s.strip()]
    if not lines:
        raise MVSFormatError.at(path, "empty file (only whitespace)")
    return lines


def _parse_floats(path: PathLike, line: int, text: str, what: str, count: int | None = None) -> list[float]:
    """Parse the whitespace-separated finite numbers of one line; ``count`` = how many are required."""
    values = []
    for token in text.split():
        try:
            value = float(token)
        except ValueError:
            raise MVSFormatError.at(path, f"non-numeric entry {token!r} in {what}", line) from None
        if not math.isfinite(value):
            raise MVSFormatError.at(path, f"non-finite entry {token!r} in {what}", line)
        values.append(value)
    if count is not None and len(values) != count:
        raise MVSFormatError.at(
            path, f"expected {count} numbers in {what}, got {len(values)}: {text!r}", line
        )
    return values


def _parse_int(path: PathLike, line: int, token: str, what: str) -> int:
    try:
        value = int(token)
    except ValueError:
        raise MVSFormatError.at(path, f"expected an integer {what}, got {token!r}", line) from None
    if value < 0:
        raise MVSFormatError.at(path, f"expected a non-negative {what}, got {value}", line)
    return value


def _fmt(value: float) -> str:
    """Shortest text that reads back to the same float64."""
    return repr(float(value))


# --- PFM
# magic, width, height, scale, then exactly one whitespace byte before the raster (Netpbm PFM definition).
_PFM_HEADER = re.compile(rb"(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s")


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file.

    Args:
        path: ``.pfm`` file, ``Pf`` (greyscale) or ``PF`` (colour) with a negative (little-endian) or positive
            (big-endian) scale; the magnitude of the scale is ignored.

    Returns:
        float32 array ``[H, W]`` (``Pf``) or ``[H, W, 3]`` (``PF``), top row first, C-contiguous.
    """
    data = _read_bytes(path)
    match = _PFM_HEADER.match(data, 0, 256)
    if not data.startswith((b"PF", b"Pf")) or match is None or match.group(1) not in (b"PF", b"Pf"):
        raise MVSFormatError.at(
            path,
            f"bad PFM header: expected 'PF' or 'Pf', 'width height', 'scale'; file starts with {data[:24]!r}",
            1,
        )

    def line_of(group: int) -> int:
        return data.count(b"\n", 0, match.start(group)) + 1

    def token(group: int) -> str:
        return match.group(group).decode("ascii", errors="replace")

    dims = []
    for group, name in ((2, "width"), (3, "height")):
        if not match.group(group).isdigit() or int(match.group(group)) == 0:
            raise MVSFormatError.at(
                path,
                f"bad PFM header: {name} must be a positive integer, got {token(group)!r}",
                line_of(group),
            )
        dims.append(int(match.group(group)))
    width, height = dims
    try:
        scale = float(token(4))
    except ValueError:
        scale = math.nan
    if not math.isfinite(scale) or scale == 0:
        raise MVSFormatError.at(
            path,
            f"bad PFM header: scale must be a non-zero number (negative = little-endian), got {token(4)!r}",
            line_of(4),
        )

    channels = 3 if match.group(1) == b"PF" else 1
    expected = width * height * channels * 4
    body = len(data) - match.end()
    if body != expected:
        problem = "truncated" if body < expected else "too long"
        raise MVSFormatError.at(
            path,
            f"{problem}: header says {width}x{height}x{channels} float32 = "
            f"{expected} bytes of data, file has {body}",
        )
    raster = np.frombuffer(
        data, dtype="<f4" if scale < 0 else ">f4", count=width * height * channels, offset=match.end()
    )
    shape = (height, width) if channels == 1 else (height, width, 3)
    # PFM stores the bottom row first.
    return np.ascontiguousarray(np.flipud(raster.reshape(shape)), dtype=np.float32)


def write_pfm(path: PathLike, array: np.ndarray) -> None:
    """Write ``[H, W]`` as ``Pf`` or ``[H, W, 3]`` as ``PF``: little-endian (scale -1), bottom row first.

    Values are cast to float32; non-finite values are written as they are (:func:`read_depth` rejects them).
    """
    array = np.asarray(array)
    if not (array.ndim == 2 or (array.ndim == 3 and array.shape[2] == 3)) or 0 in array.shape:
        raise ValueError(
            f"{os.fspath(path)}: PFM needs a non-empty [H, W] or [H, W, 3] array, got {array.shape}"
        )
    if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
        raise ValueError(f"{os.fspath(path)}: PFM needs real numbers, got dtype {array.dtype}")
    magic = "Pf" if array.ndim == 2 else "PF"
    header = f"{magic}\n{array.shape[1]} {array.shape[0]}\n-1.0\n".encode("ascii")
    atomic_write(path, header + np.flipud(array).astype("<f4").tobytes())


def read_depth(path: PathLike, *, allow_nonfinite: bool = False) -> np.ndarray:
    """Read a depth map from a ``Pf`` PFM and check it: single channel, finite, non-negative (0 = invalid).

    Args:
        path: ``.pfm`` file.
        allow_nonfinite: accept NaN/inf and return them unchanged (negative finite values still raise).

    Returns:
        float32 ``[H, W]``, top row first.
    """
    depth = read_pfm(path)
    if depth.ndim != 2:
        raise MVSFormatError.at(path, "expected a single-channel depth map ('Pf'), got a 3-channel 'PF' file")
    finite = np.isfinite(depth)
    bad = depth.size - int(np.count_nonzero(finite))
    if bad and not allow_nonfinite:
        raise MVSFormatError.at(
            path,
            f"{bad} non-finite value(s) (NaN/inf) in the {depth.shape[1]}x"
            f"{depth.shape[0]} depth map; depth must be finite (0 = invalid)",
        )
    negative = finite & (depth < 0)
    if negative.any():
        raise MVSFormatError.at(
            path,
            f"{int(np.count_nonzero(negative))} negative depth value(s) (min "
            f"{float(depth[negative].min()):g}); depth must be >= 0 (0 = invalid)",
        )
    return depth


# --- camera
@dataclass(eq=False)
class Camera:
    """One MVSNet ``cam.txt``.

    Attributes:
        extrinsic: float64 ``[4, 4]`` world -> camera.
        intrinsic: float64 ``[3, 3]`` K, in pixels of the image the file belongs to.
        depth_min: first depth hypothesis (``None`` only for cameras built in code without a range).
        depth_interval: spacing of the hypotheses, as written in the file (no ``interval_scale`` applied).
        depth_num: number of hypotheses, when the file gives it.
        depth_max: last depth, when the file gives it.
        path: the file it was read from, if any.
    """

    extrinsic: np.ndarray
    intrinsic: np.ndarray
    depth_min: float | None = None
    depth_interval: float | None = None
    depth_num: int | None = None
    depth_max: float | None = None
    path: str | None = None

    def __post_init__(self) -> None:
        self.extrinsic = np.array(self.extrinsic, dtype=np.float64)
        self.intrinsic = np.array(self.intrinsic, dtype=np.float64)
        if self.extrinsic.shape != (4, 4) or self.intrinsic.shape != (3, 3):
            raise ValueError(
                f"Camera needs a 4x4 extrinsic and a 3x3 intrinsic, got {self.extrinsic.shape} "
                f"and {self.intrinsic.shape}"
            )


DepthLine = Literal["auto", "min_interval", "min_max"]


def _next_entry(entries: list[tuple[int, str]], index: int, path: PathLike, expected: str) -> tuple[int, str]:
    if index >= len(entries):
        last = entries[-1][0] if entries else 0
        raise MVSFormatError.at(path, f"truncated: file ends after line {last}, expected {expected}")
    return entries[index]


def read_cam(path: PathLike, depth_line: DepthLine = "auto") -> Camera:
    """Read an MVSNet camera file.

    Layout (blank lines are ignored)::

        extrinsic
        4 rows of 4 numbers      world -> camera, last row 0 0 0 1
        intrinsic
        3 rows of 3 numbers      K: fx > 0, fy > 0, K[1, 0] = 0, last row 0 0 1
        depth line               2, 3 or 4 numbers

    The depth line is ``min interval`` (DTU), ``min interval num`` or ``min interval num max`` (DTU test,
    BlendedMVS), or ``min max`` (Tanks and Temples ``cams_1``, COLMAP conversions). Two numbers are ambiguous:
    ``depth_line`` decides how to read them; it has no effect on 3- or 4-number lines.

    Args:
        path: the camera file.
        depth_line: ``"min_interval"`` or ``"min_max"`` for a 2-number line; ``"auto"`` reads it as
            ``min max`` when the second number is larger than the first, else as ``min interval``. ``"auto"``
            misreads a ``min interval`` line whose interval exceeds depth_min (e.g. ``0.1 0.5``): pass the
            layout explicitly when the dataset's convention is known.

    Returns:
        :class:`Camera` with ``depth_min`` always set and the fields the line does not give set to ``None``.
    """
    if depth_line not in ("auto", "min_interval", "min_max"):
        raise ValueError(f"depth_line must be 'auto', 'min_interval' or 'min_max', got {depth_line!r}")
    entries = _numbered_lines(path)
    pos = 0

    def matrix(keyword: str, rows: int) -> np.ndarray:
        nonlocal pos
        line, text = _next_entry(entries, pos, path, f"the {keyword!r} line")
        if text.lower() != keyword:
            raise MVSFormatError.at(path, f"expected {keyword!r}, got {text!r}", line)
        pos += 1
        values = []
        for r in range(rows):
            what = f"{keyword} row {r + 1} of {rows}"
            line, text = _next_entry(entries, pos, path, what)
            if text.lower() in ("extrinsic", "intrinsic"):
                raise MVSFormatError.at(
                    path,
                    f"found {text!r} after {r} {keyword} row(s): the {keyword} must be {rows}x{rows}",
                    line,
                )
            values.append(_parse_floats(path, line, text, what, rows))
            pos += 1
        return np.array(values, dtype=np.float64)

    extrinsic = matrix("extrinsic", 4)
    if not np.allclose(extrinsic[3], [0, 0, 0, 1], rtol=0, atol=_EXACT_ATOL):
        raise MVSFormatError.at(
            path, f"last extrinsic row must be '0 0 0 1', got {extrinsic[3].tolist()}", entries[pos - 1][0]
        )
    rotation = extrinsic[:3, :3]
    if np.abs(rotation.T @ rotation - np.eye(3)).max() > _ROTATION_ATOL or np.linalg.det(rotation) < 0:
        raise MVSFormatError.at(
            path,
            f"extrinsic rotation block (rows 1-3, columns 1-3) is not a rotation matrix: {rotation.tolist()}",
            entries[pos - 4][0],
        )

    intrinsic = matrix("intrinsic", 3)
    k_line = entries[pos - 3][0]
    if not np.allclose(intrinsic[2], [0, 0, 1], rtol=0, atol=_EXACT_ATOL):
        raise MVSFormatError.at(
            path, f"last intrinsic row must be '0 0 1', got {intrinsic[2].tolist()}", entries[pos - 1][0]
        )
    if intrinsic[0, 0] <= 0 or intrinsic[1, 1] <= 0 or abs(intrinsic[1, 0]) > _EXACT_ATOL:
        raise MVSFormatError.at(
            path,
            f"intrinsic must be upper triangular with fx > 0 and fy > 0, got "
            f"{intrinsic[:2].tolist()} in its first two rows",
            k_line,
        )

    line, text = _next_entry(entries, pos, path, "the depth line ('min interval [num [max]]' or 'min max')")
    values = _parse_floats(path, line, text, "the depth line")
    if not 2 <= len(values) <= 4:
        raise MVSFormatError.at(
            path,
            f"depth line must hold 2 to 4 numbers ('min interval [num [max]]' or "
            f"'min max'), got {len(values)}: {text!r}",
            line,
        )
    if pos + 1 < len(entries):
        extra_line, extra = entries[pos + 1]
        raise MVSFormatError.at(path, f"unexpected content after the depth line: {extra!r}", extra_line)

    interval = num = depth_max = None
    if len(values) == 2:
        layout = depth_line
        if layout == "auto":
            layout = "min_max" if values[1] > values[0] else "min_interval"
        depth_min, second = values
        if layout == "min_max":
            depth_max = second
        else:
            interval = second
    else:
        depth_min, interval, num_value = values[:3]
        if num_value != int(num_value) or num_value < 1:
            raise MVSFormatError.at(
                path, f"depth line: number of depths must be a positive integer, got {num_value:g}", line
            )
        num = int(num_value)
        depth_max = values[3] if len(values) == 4 else None

    if depth_min <= 0:
        raise MVSFormatError.at(path, f"depth line: depth_min must be > 0, got {depth_min:g}", line)
    if interval is not None and interval <= 0:
        raise MVSFormatError.at(path, f"depth line: depth_interval must be > 0, got {interval:g}", line)
    if depth_max is not None and depth_max <= depth_min:
        raise MVSFormatError.at(
            path, f"depth line: depth_max ({depth_max:g}) must be > depth_min ({depth_min:g})", line
        )
    return Camera(extrinsic, intrinsic, depth_min, interval, num, depth_max, os.fspath(path))


def write_cam(path: PathLike, camera: Camera) -> None:
    """Write ``camera`` in the MVSNet layout (``extrinsic`` / 4 rows / blank / ``intrinsic`` / 3 rows /
    blank / depth line).

    The depth line is ``min interval [num [max]]`` when ``depth_interval`` is set, else ``min max``; numbers
    are written with full float64 precision.
    """
    c = camera
    if c.depth_min is None or (c.depth_interval is None and c.depth_max is None):
        raise ValueError(f"{os.fspath(path)}: a cam.txt needs depth_min and depth_interval or depth_max")
    if c.depth_interval is None:
        if c.depth_num is not None:
            raise ValueError(f"{os.fspath(path)}: depth_num can only be written together with depth_interval")
        depth = [c.depth_min, c.depth_max]
    elif c.depth_num is None:
        if c.depth_max is not None:
            raise ValueError(
                f"{os.fspath(path)}: depth_max with depth_interval needs depth_num ('min interval num max')"
            )
        depth = [c.depth_min, c.depth_interval]
    else:
        depth = [c.depth_min, c.depth_interval, c.depth_num] + ([] if c.depth_max is None else [c.depth_max])

    def rows(m: np.ndarray) -> list[str]:
        return [" ".join(_fmt(v) for v in row) for row in m]

    depth_text = " ".join(str(int(v)) if i == 2 else _fmt(v) for i, v in enumerate(depth))
    lines = ["extrinsic", *rows(c.extrinsic), "", "intrinsic", *rows(c.intrinsic), "", depth_text]
    atomic_write(path, ("\n".join(lines) + "\n").encode("ascii"))


# --- pair
Pairs = dict[int, list[tuple[int, float]]]


def read_pair(path: PathLike) -> Pairs:
    """Read a view-selection file.

    Layout: the number of views N, then per view two lines: the reference id, then
    ``count id score id score ...``. Ids need not be contiguous; blank lines and trailing spaces are ignored.

    Returns:
        ``{ref id: [(source id, score), ...]}`` in file order (references and their sources).
    """
    entries = _numbered_lines(path)
    line, text = entries[0]
    num_views = _parse_int(path, line, text, "number of views on the first line")
    if 1 + 2 * num_views < len(entries):
        extra_line, extra = entries[1 + 2 * num_views]
        raise MVSFormatError.at(
            path, f"first line says {num_views} views, but more lines follow: {extra!r}", extra_line
        )
    pairs: Pairs = {}
    ref_lines: dict[int, int] = {}
    for k in range(num_views):
        expected = f"view {k + 1} of {num_views} (two lines: reference id, then 'count id score ...')"
        line, text = _next_entry(entries, 1 + 2 * k, path, expected)
        tokens = text.split()
        if len(tokens) != 1:
            raise MVSFormatError.at(
                path, f"expected a single reference view id, got {text!r} (missing line?)", line
            )
        ref = _parse_int(path, line, tokens[0], "reference view id")
        if ref in ref_lines:
            raise MVSFormatError.at(
                path, f"duplicate reference view {ref} (first listed on line {ref_lines[ref]})", line
            )
        ref_lines[ref] = line

        line, text = _next_entry(entries, 2 + 2 * k, path, f"the source list of view {ref}")
        tokens = text.split()
        count = _parse_int(path, line, tokens[0], f"source count for view {ref}")
        if len(tokens) != 1 + 2 * count:
            raise MVSFormatError.at(
                path,
                f"view {ref}: count says {count} sources, expected {1 + 2 * count} "
                f"numbers on the line, got {len(tokens)} (missing line?)",
                line,
            )
        ids = [_parse_int(path, line, t, f"source view id for view {ref}") for t in tokens[1::2]]
        scores = _parse_floats(path, line, " ".join(tokens[2::2]), f"the source scores of view {ref}")
        if ref in ids:
            raise MVSFormatError.at(path, f"view {ref} lists itself as a source", line)
        if len(set(ids)) != len(ids):
            raise MVSFormatError.at(path, f"view {ref} lists a source more than once: {ids}", line)
        pairs[ref] = list(zip(ids, scores, strict=True))
    return pairs


def write_pair(path: PathLike, pairs: Mapping[int, Sequence[tuple[int, float]]]) -> None:
    """Write ``{ref id: [(source id, score), ...]}`` as a ``pair.txt`` (order kept)."""
    lines = [str(len(pairs))]
    for ref, sources in pairs.items():
        if int(ref) != ref or any(int(s) != s for s, _ in sources):
            raise ValueError(f"{os.fspath(path)}: view ids must be integers, got {ref} -> {list(sources)}")
        lines.append(str(int(ref)))
        lines.append(" ".join([str(len(sources))] + [f"{int(s)} {_fmt(score)}" for s, score in sources]))
    atomic_write(path, ("\n".join(lines) + "\n").encode("ascii"))


def check_pair_views(
    pairs: Mapping[int, Sequence[tuple[int, float]]],
    existing_ids: Iterable[int],
    pair_path: PathLike,
    *,
    image_dir: PathLike | None = None,
) -> None:
    """Raise :class:`MVSFormatError` naming ``pair_path`` if a listed view id is not in ``existing_ids``.

    Args:
        pairs: as returned by :func:`read_pair`.
        existing_ids: ids of the views that have an image file.
        pair_path: the pair file, named in the error.
        image_dir: where the images were looked for, named in the error when given.
    """
    existing = set(existing_ids)
    missing: dict[int, int] = {}  # missing id -> a reference view that needs it
    for ref, sources in pairs.items():
        for view in (ref, *(s for s, _ in sources)):
            if view not in existing:
                missing.setdefault(view, ref)
    if missing:
        first = min(missing)
        shown = ", ".join(str(v) for v in sorted(missing)[:10]) + (", ..." if len(missing) > 10 else "")
        where = "" if image_dir is None else f" in {os.fspath(image_dir)}"
        raise MVSFormatError.at(
            pair_path,
            f"{len(missing)} listed view id(s) have no image file{where}: "
            f"{shown} (view {first} is used by reference view "
            f"{missing[first]})",
        )


# --- PLY point clouds
_PLY_FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}  # -> byte order
_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_PLY_HEADER_MAX = 1 << 16  # bytes searched for 'end_header'; real headers are a few hundred
_PLY_END = re.compile(rb"\nend_header[ \t]*\r?\n")


@dataclass(frozen=True)
class PlyElement:
    """One element of a PLY header: its ``name``, ``count`` items and ``properties`` as ``(name, numpy type
    code)``, the code ``None`` for a list property."""

    name: str
    count: int
    properties: tuple[tuple[str, str | None], ...]

    def record(self, byte_order: str) -> np.dtype | None:
        """The packed binary record of one item; None when a list property makes its size vary."""
        if any(code is None for _, code in self.properties):
            return None
        return np.dtype([(name, byte_order + code) for name, code in self.properties])


@dataclass(frozen=True)
class PlyHeader:
    """A parsed PLY header: ``format`` (a key of the PLY formats: ascii, binary_little_endian,
    binary_big_endian), the ``elements`` in file order, and ``body_offset``, the header's length in bytes."""

    format: str
    elements: tuple[PlyElement, ...]
    body_offset: int


def _ply_error(path: PathLike, what: str, problem: str, line: int | None = None) -> MVSFormatError:
    return MVSFormatError.at(path, f"{what}: {problem}", line)


def _ply_property(path: PathLike, what: str, number: int, words: list[str]) -> tuple[str, str | None]:
    """``(name, numpy type code)`` of a ``property TYPE NAME`` or ``property list COUNT ITEM NAME`` line."""
    if len(words) == 3 and words[1] in _PLY_TYPES:
        return words[2], _PLY_TYPES[words[1]]
    if len(words) == 5 and words[1] == "list" and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES:
        return words[4], None
    raise _ply_error(
        path,
        what,
        f"bad PLY property line {' '.join(words)!r} (expected 'property TYPE NAME' "
        f"or 'property list COUNT_TYPE ITEM_TYPE NAME', TYPE one of "
        f"{', '.join(_PLY_TYPES)})",
        number,
    )


def read_ply_header(path: PathLike, what: str = "point cloud") -> PlyHeader:
    """Parse the header of a PLY file (``ply``, ``format``, ``element`` / ``property`` lines, ``end_header``).

    Raises:
        MVSFormatError: not a PLY file, or a header line that is not PLY (named with its line number).
    """
    with open(path, "rb") as f:
        head = f.read(_PLY_HEADER_MAX)
    if not head.startswith((b"ply\n", b"ply\r\n")):
        raise _ply_error(path, what, "not a PLY file (it does not start with 'ply')")
    end = _PLY_END.search(head)
    if end is None:
        raise _ply_error(
            path,
            what,
            f"no 'end_header' line in the first {_PLY_HEADER_MAX} bytes: not a PLY "
            f"header (truncated or corrupt)",
        )
    fmt, elements = None, []  # elements: [name, count, properties]
    for number, raw in enumerate(head[: end.start()].split(b"\n")[1:], start=2):
        words = raw.decode("ascii", "replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3 and words[1] in _PLY_FORMATS and fmt is None:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            elements[-1][2].append(_ply_property(path, what, number, words))
        else:
            raise _ply_error(
                path,
                what,
                f"unexpected PLY header line {raw.decode('ascii', 'replace')!r} "
                f"(expected: format ascii|binary_little_endian|binary_big_endian "
                f"1.0, comment, element NAME COUNT, property ...)",
                number,
            )
    if fmt is None:
        raise _ply_error(path, what, "the PLY header has no 'format' line")
    return PlyHeader(fmt, tuple(PlyElement(n, c, tuple(p)) for n, c, p in elements), end.end())


def _ply_vertex(
    path: PathLike, what: str, header: PlyHeader
) -> tuple[PlyElement, list[PlyElement], list[PlyElement]]:
    """The vertex element with x, y, z properties, and the elements before and after it."""
    names = [e.name for e in header.elements]
    if "vertex" not in names or header.elements[names.index("vertex")].count == 0:
        raise _ply_error(path, what, "the PLY file has no points")
    at = names.index("vertex")
    vertex, before, after = header.elements[at], list(header.elements[:at]), list(header.elements[at + 1 :])
    types = dict(vertex.properties)
    if any(types.get(axis) is None for axis in "xyz"):
        raise _ply_error(
            path,
            what,
            f"the vertex element has no x, y, z number properties (it has {', '.join(types) or 'none'})",
        )
    if vertex.record("") is None or any(e.record("") is None for e in before):
        raise _ply_error(path, what, "list properties in or before the vertex element are not supported")
    return vertex, before, after


def _ply_binary_points(path: PathLike, what: str, header: PlyHeader) -> np.ndarray:
    vertex, before, after = _ply_vertex(path, what, header)
    order = _PLY_FORMATS[header.format]
    record = vertex.record(order)
    start = header.body_offset + sum(e.count * e.record(order).itemsize for e in before)
    stop = start + vertex.count * record.itemsize
    # the elements after the vertices (e.g. faces) fix the file size too unless their items vary in size
    rest = [e.record(order) for e in after]
    expected = (
        None if None in rest else stop + sum(e.count * r.itemsize for e, r in zip(after, rest, strict=True))
    )
    size = os.stat(path).st_size
    if size < stop or (expected is not None and size != expected):
        raise _ply_error(
            path,
            what,
            f"{size} bytes, but its header declares {vertex.count} vertices of "
            f"{record.itemsize} bytes ({expected or stop} bytes): truncated or "
            f"corrupt",
        )
    records = np.fromfile(path, record, count=vertex.count, offset=start)
    return np.stack([records[axis] for axis in "xyz"], axis=1).astype(np.float64)


def _ply_ascii_points(path: PathLike, what: str, header: PlyHeader) -> np.ndarray:
    vertex, before, _ = _ply_vertex(path, what, header)
    names = [name for name, _ in vertex.properties]
    with open(path, "rb") as f:
        f.seek(header.body_offset)
        for _ in range(sum(e.count for e in before)):
            f.readline()
        try:
            with warnings.catch_warnings():  # blank lines are skipped, and numpy says so
                warnings.simplefilter("ignore", UserWarning)
                values = np.loadtxt(f, np.float64, comments=None, max_rows=vertex.count, ndmin=2)
        except ValueError as err:
            raise _ply_error(
                path, what, f"vertex data is not {len(names)} numbers per line ({err})"
            ) from None
    if len(values) < vertex.count:
        raise _ply_error(
            path,
            what,
            f"truncated: its header declares {vertex.count} vertices, the file holds {len(values)}",
        )
    if values.shape[1] != len(names):
        raise _ply_error(
            path,
            what,
            f"vertex lines hold {values.shape[1]} numbers, the header declares "
            f"{len(names)} properties ({' '.join(names)})",
        )
    return values[:, [names.index(axis) for axis in "xyz"]]


def read_ply_points(path: PathLike, what: str = "point cloud") -> np.ndarray:
    """The vertex coordinates of a PLY file, checked: the body holds every vertex its header declares (binary:
    the file size is exactly what the header implies; ascii: enough lines of the declared width) and every
    coordinate is finite. Any other properties (colours, normals) are skipped.

    Args:
        path: a ``.ply`` file (ascii or binary of either byte order; no list properties in or before the
            vertex element).
        what: what the file is, for the error messages (e.g. ``"reconstruction"``).

    Returns:
        ``[N, 3]`` float64, N ≥ 1, in file order.

    Raises:
        MVSFormatError: ``"<path>: <what>: <problem>"`` for a bad header, a truncated or overlong body, no
            points, or NaN / infinite coordinates.
    """
    header = read_ply_header(path, what)
    read = _ply_ascii_points if header.format == "ascii" else _ply_binary_points
    points = read(path, what, header)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise _ply_error(
            path,
            what,
            f"{int(bad.sum())} of {len(points)} vertices have NaN or infinite "
            f"coordinates (the first is vertex {int(np.argmax(bad))}): corrupt",
        )
    return points


# --- images
def _decode(path: PathLike, flags: int) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(_read_bytes(path), dtype=np.uint8), flags)
    if image is None:
        raise MVSFormatError.at(path, "cannot be decoded as an image (corrupt or unsupported format)")
    return image


def read_image(path: PathLike) -> np.ndarray:
    """Read an image as uint8 RGB ``[H, W, 3]`` (grey replicated, alpha dropped, 16-bit scaled to 8)."""
    return cv2.cvtColor(_decode(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def read_gray(path: PathLike) -> np.ndarray:
    """Read an image as uint8 greyscale ``[H, W]`` (e.g. DTU ``depth_visual`` masks)."""
    return _decode(path, cv2.IMREAD_GRAYSCALE)


def write_image(path: PathLike, image: np.ndarray) -> None:
    """Write uint8 RGB ``[H, W, 3]`` or greyscale ``[H, W]``; the suffix picks the format (.png, .jpg...)."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise ValueError(
            f"{os.fspath(path)}: expected uint8 [H, W, 3] RGB or [H, W] greyscale, got "
            f"{image.dtype} {image.shape}"
        )
    suffix = Path(path).suffix
    bgr = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    try:
        ok, buffer = cv2.imencode(suffix, bgr)
    except cv2.error:
        ok = False
    if not ok:
        raise ValueError(f"{os.fspath(path)}: cannot encode an image with suffix {suffix!r}")
    atomic_write(path, buffer.tobytes())
