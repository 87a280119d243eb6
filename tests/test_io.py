"""gcmvs.data.io: byte-exact PFM, cam.txt / pair.txt layouts, validation messages, real files."""

from __future__ import annotations

import os
import pickle
import re
import struct
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest

from gcmvs.data import io
from gcmvs.data.io import (
    Camera,
    MVSFormatError,
    check_pair_views,
    read_cam,
    read_depth,
    read_gray,
    read_image,
    read_pair,
    read_pfm,
    read_ply_header,
    read_ply_points,
    write_cam,
    write_image,
    write_pair,
    write_pfm,
)

REAL = Path(__file__).resolve().parents[2] / "shared" / "real"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason="shared/real (real MVS files) not beside the repo")


def _hand_pfm(array: np.ndarray, little_endian: bool, scale: str = "1.0") -> bytes:
    """A PFM built value by value: header, then rows from the bottom up, each value packed on its own."""
    h, w = array.shape[:2]
    magic = "PF" if array.ndim == 3 else "Pf"
    sign = "-" if little_endian else ""
    out = bytearray(f"{magic}\n{w} {h}\n{sign}{scale}\n".encode())
    for y in reversed(range(h)):
        for x in range(w):
            for value in np.atleast_1d(array[y, x]):
                out += struct.pack("<f" if little_endian else ">f", float(value))
    return bytes(out)


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _camera(rng: np.random.Generator, **depth) -> Camera:
    extrinsic = np.eye(4)
    extrinsic[:3, :3] = _rotation(rng)
    extrinsic[:3, 3] = rng.normal(scale=300, size=3)
    intrinsic = np.array(
        [
            [rng.uniform(100, 3000), 0.3, rng.uniform(10, 900)],
            [0.0, rng.uniform(100, 3000), rng.uniform(10, 900)],
            [0.0, 0.0, 1.0],
        ]
    )
    return Camera(extrinsic, intrinsic, **depth)


CAM_TEXT = """extrinsic
1 0 0 10
0 1 0 -20
0 0 1 30
0 0 0 1

intrinsic
100 0 80
0 110 64
0 0 1

{depth}
"""


def _expect(path: Path, match: str, reader=read_cam, **kwargs) -> MVSFormatError:
    with pytest.raises(MVSFormatError) as info:
        reader(path, **kwargs)
    message = str(info.value)
    assert str(path) in message, message
    assert match in message, message
    return info.value


# --- errors
def test_error_type_survives_pickling_and_worker_reraise():
    err = MVSFormatError.at("a/b.txt", "bad thing", 3)
    assert str(err) == "a/b.txt, line 3: bad thing" and err.path == "a/b.txt" and err.line == 3
    again = pickle.loads(pickle.dumps(err))
    assert type(again) is MVSFormatError and str(again) == str(err)
    assert isinstance(type(err)(str(err)), MVSFormatError)  # how DataLoader workers re-raise
    assert isinstance(err, ValueError)


# --- PFM
@pytest.mark.parametrize("shape", [(3, 4), (1, 1), (5, 7, 3)])
def test_write_pfm_is_byte_identical_to_hand_built_little_endian(tmp_path, shape):
    array = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    path = tmp_path / "a.pfm"
    write_pfm(path, array)
    written = path.read_bytes()
    assert written == _hand_pfm(array, little_endian=True)
    header = len(f"{'PF' if len(shape) == 3 else 'Pf'}\n{shape[1]} {shape[0]}\n-1.0\n")
    first_value = np.atleast_1d(array[-1, 0])[0]
    assert written[header : header + 4] == struct.pack("<f", first_value)  # bottom row first


@pytest.mark.parametrize("little_endian", [True, False])
@pytest.mark.parametrize("shape", [(4, 6), (2, 3, 3)])
def test_read_pfm_both_endiannesses_top_row_first(tmp_path, little_endian, shape):
    array = np.arange(np.prod(shape), dtype=np.float32).reshape(shape) * 0.5 - 3
    path = tmp_path / "a.pfm"
    path.write_bytes(_hand_pfm(array, little_endian, scale="2.5"))  # magnitude of the scale is ignored
    out = read_pfm(path)
    assert out.dtype == np.float32 and out.dtype.isnative and out.flags.c_contiguous and out.flags.writeable
    np.testing.assert_array_equal(out, array)


def test_pfm_round_trip_keeps_float64_input_as_float32_and_nonfinite(tmp_path):
    array = np.random.default_rng(1).normal(size=(9, 5)) * 1e3
    array[2, 3], array[0, 0] = np.nan, -np.inf
    write_pfm(tmp_path / "a.pfm", array)
    np.testing.assert_array_equal(read_pfm(tmp_path / "a.pfm"), array.astype(np.float32))


def test_read_pfm_accepts_header_variants(tmp_path):
    array = np.array([[1.0, 2.0], [3.0, 4.0]], np.float32)
    raster = np.flipud(array).astype("<f4").tobytes()
    for header in (b"Pf\n2 2\n-1.000000\n", b"Pf\n2\n2\n-1\n", b"Pf 2 2 -1.0\n"):
        (tmp_path / "a.pfm").write_bytes(header + raster)
        np.testing.assert_array_equal(read_pfm(tmp_path / "a.pfm"), array)


def test_write_pfm_rejects_bad_arrays(tmp_path):
    for bad in (np.zeros((2, 2, 2)), np.zeros((0, 3)), np.zeros((2, 2), dtype=bool), np.zeros(4)):
        with pytest.raises(ValueError, match="a.pfm"):
            write_pfm(tmp_path / "a.pfm", bad)
    assert not (tmp_path / "a.pfm").exists()


_GOOD_RASTER = np.zeros(6, "<f4").tobytes()


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"", "empty file"),
        (b"P5\n3 2\n255\n" + bytes(6), "bad PFM header: expected 'PF' or 'Pf'"),
        (b"PFX\n3 2\n-1\n" + _GOOD_RASTER, "bad PFM header"),
        (b"Pf\n3.5 2\n-1\n" + _GOOD_RASTER, "line 2: bad PFM header: width must be a positive integer"),
        (b"Pf\n3 0\n-1\n" + _GOOD_RASTER, "height must be a positive integer"),
        (b"Pf\n3 2\n0\n" + _GOOD_RASTER, "line 3: bad PFM header: scale must be a non-zero number"),
        (b"Pf\n3 2\nabc\n" + _GOOD_RASTER, "scale must be a non-zero number"),
        (
            b"Pf\n3 2\n-1\n" + _GOOD_RASTER[:-5],
            "truncated: header says 3x2x1 float32 = 24 bytes of data, file has 19",
        ),
        (b"PF\n3 2\n-1\n" + _GOOD_RASTER, "truncated: header says 3x2x3 float32 = 72 bytes"),
        (b"Pf\n3 2\n-1\n" + _GOOD_RASTER + b"\0\0\0\0", "too long"),
    ],
)
def test_read_pfm_malformed(tmp_path, content, match):
    path = tmp_path / "bad.pfm"
    path.write_bytes(content)
    _expect(path, match, read_pfm)


def test_read_depth_validation(tmp_path):
    depth = np.full((4, 5), 500.0, np.float32)
    depth[1, 1] = 0.0  # 0 = invalid, accepted
    write_pfm(tmp_path / "ok.pfm", depth)
    np.testing.assert_array_equal(read_depth(tmp_path / "ok.pfm"), depth)

    nan = depth.copy()
    nan[0, 0], nan[3, 4] = np.nan, np.inf
    write_pfm(tmp_path / "nan.pfm", nan)
    _expect(tmp_path / "nan.pfm", "2 non-finite value(s) (NaN/inf) in the 5x4 depth map", read_depth)
    out = read_depth(tmp_path / "nan.pfm", allow_nonfinite=True)
    assert np.isnan(out[0, 0]) and np.isinf(out[3, 4])

    negative = depth.copy()
    negative[2, :3] = -1.5
    write_pfm(tmp_path / "neg.pfm", negative)
    _expect(tmp_path / "neg.pfm", "3 negative depth value(s) (min -1.5)", read_depth)
    _expect(tmp_path / "neg.pfm", "negative depth", read_depth, allow_nonfinite=True)

    write_pfm(tmp_path / "rgb.pfm", np.ones((4, 5, 3)))
    _expect(tmp_path / "rgb.pfm", "expected a single-channel depth map", read_depth)


# --- cam.txt
@pytest.mark.parametrize(
    "depth",
    [
        {"depth_min": 425.0, "depth_interval": 2.5},
        {"depth_min": 425.0, "depth_interval": 2.5, "depth_num": 192},
        {"depth_min": 0.123456789012345, "depth_interval": 1e-3, "depth_num": 128, "depth_max": 0.251},
        {"depth_min": 4.336407, "depth_max": 8.482101},
    ],
)
def test_cam_round_trip_is_exact(tmp_path, depth):
    camera = _camera(np.random.default_rng(2), **depth)
    path = tmp_path / "00000003_cam.txt"
    write_cam(path, camera)
    mode = "min_max" if "depth_interval" not in depth else "min_interval"
    back = read_cam(path, depth_line=mode)
    np.testing.assert_array_equal(back.extrinsic, camera.extrinsic)
    np.testing.assert_array_equal(back.intrinsic, camera.intrinsic)
    for field in ("depth_min", "depth_interval", "depth_num", "depth_max"):
        assert getattr(back, field) == depth.get(field), field
    assert back.path == str(path) and back.extrinsic.dtype == np.float64


def test_write_cam_layout_matches_positional_readers(tmp_path):
    """The reference loaders read cam.txt by line number: 1-4 extrinsic, 7-9 K, 11 depth (0-based)."""
    camera = _camera(
        np.random.default_rng(3), depth_min=425.0, depth_interval=2.5, depth_num=192, depth_max=905.0
    )
    write_cam(tmp_path / "c.txt", camera)
    text = (tmp_path / "c.txt").read_text()
    lines = text.split("\n")
    assert text.endswith("\n") and len(lines) == 13 and lines[12] == ""
    assert lines[0] == "extrinsic" and lines[5] == "" and lines[6] == "intrinsic" and lines[10] == ""
    np.testing.assert_array_equal(
        np.array([[float(v) for v in row.split()] for row in lines[1:5]]), camera.extrinsic
    )
    np.testing.assert_array_equal(
        np.array([[float(v) for v in row.split()] for row in lines[7:10]]), camera.intrinsic
    )
    assert lines[11] == "425.0 2.5 192 905.0"


def test_write_cam_rejects_unwritable_depth(tmp_path):
    rng = np.random.default_rng(4)
    for depth in (
        {},
        {"depth_min": 1.0},
        {"depth_min": 1.0, "depth_max": 2.0, "depth_num": 5},
        {"depth_min": 1.0, "depth_interval": 0.1, "depth_max": 2.0},
    ):
        with pytest.raises(ValueError, match="c.txt"):
            write_cam(tmp_path / "c.txt", _camera(rng, **depth))
    with pytest.raises(ValueError, match="4x4 extrinsic"):
        Camera(np.eye(4)[:3], np.eye(3))


@pytest.mark.parametrize(
    ("line", "mode", "expected"),
    [
        ("425.0 2.5", "auto", (425.0, 2.5, None, None)),
        ("4.336407 8.482101", "auto", (4.336407, None, None, 8.482101)),
        ("0.1 0.5", "auto", (0.1, None, None, 0.5)),  # the documented ambiguity of "auto"
        ("0.1 0.5", "min_interval", (0.1, 0.5, None, None)),
        ("425.0 2.5", "min_max", None),  # max < min
        ("425 2.5 192", "min_max", (425.0, 2.5, 192, None)),  # 3 or 4 numbers are never ambiguous
        ("425.0 2.0 256.0 1065.0", "auto", (425.0, 2.0, 256, 1065.0)),
    ],
)
def test_read_cam_depth_line_modes(tmp_path, line, mode, expected):
    path = tmp_path / "c.txt"
    path.write_text(CAM_TEXT.format(depth=line))
    if expected is None:
        _expect(path, "line 12: depth line: depth_max (2.5) must be > depth_min (425)", depth_line=mode)
        return
    cam = read_cam(path, depth_line=mode)
    assert (cam.depth_min, cam.depth_interval, cam.depth_num, cam.depth_max) == expected
    with pytest.raises(ValueError, match="depth_line"):
        read_cam(path, depth_line="max_min")


def test_read_cam_tolerates_crlf_spaces_blank_lines_and_no_final_newline(tmp_path):
    text = CAM_TEXT.format(depth="425.0 2.5 ").replace("\n", "  \r\n").rstrip() + "\r\n\r\n\r\n"
    path = tmp_path / "c.txt"
    path.write_bytes(text.replace("\r\n\r\nintrinsic", "\r\n\r\n\r\nintrinsic").rstrip().encode())
    cam = read_cam(path)
    assert cam.extrinsic[1, 3] == -20 and cam.intrinsic[1, 1] == 110 and cam.depth_interval == 2.5


def _cam_with(lines_to_replace: dict[int, str | None], depth: str = "425 2.5") -> str:
    lines = CAM_TEXT.format(depth=depth).split("\n")
    for index, new in lines_to_replace.items():
        lines[index] = new
    return "\n".join(line for line in lines if line is not None)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty file"),
        ("\n  \n", "empty file (only whitespace)"),
        ("extrinsic\n1 0 0 0\n0 1 0 0\n", "truncated: file ends after line 3, expected extrinsic row 3 of 4"),
        (_cam_with({12: None, 11: None}), "truncated: file ends after line 10, expected the depth line"),
        (_cam_with({2: "0 1 zero -20"}), "line 3: non-numeric entry 'zero' in extrinsic row 2 of 4"),
        (_cam_with({2: "0 1 nan -20"}), "line 3: non-finite entry 'nan'"),
        (
            _cam_with({4: None}),
            "line 6: found 'intrinsic' after 3 extrinsic row(s): the extrinsic must be 4x4",
        ),
        (_cam_with({2: "0 1 0"}), "line 3: expected 4 numbers in extrinsic row 2 of 4, got 3"),
        (_cam_with({4: "0 0 0.5 1"}), "line 5: last extrinsic row must be '0 0 0 1'"),
        (_cam_with({1: "2 0 0 10"}), "line 2: extrinsic rotation block (rows 1-3, columns 1-3) is not a rot"),
        (_cam_with({1: "-1 0 0 10"}), "is not a rotation"),  # a reflection
        (_cam_with({0: "extrinsics"}), "line 1: expected 'extrinsic', got 'extrinsics'"),
        (_cam_with({9: "0 0 2"}), "line 10: last intrinsic row must be '0 0 1'"),
        (_cam_with({7: "0 0 80"}), "line 8: intrinsic must be upper triangular with fx > 0 and fy > 0"),
        (_cam_with({8: "0 -110 64"}), "fx > 0 and fy > 0"),
        (_cam_with({8: "3 110 64"}), "upper triangular"),
        (_cam_with({8: "0 110 64 1"}), "line 9: expected 3 numbers in intrinsic row 2 of 3, got 4"),
        (_cam_with({}, depth="-425 2.5"), "line 12: depth line: depth_min must be > 0, got -425"),
        (_cam_with({}, depth="0 2.5"), "depth_min must be > 0, got 0"),
        (_cam_with({}, depth="425 0"), "depth line: depth_interval must be > 0, got 0"),
        (_cam_with({}, depth="425 2.5 192 400"), "depth_max (400) must be > depth_min (425)"),
        (_cam_with({}, depth="425 2.5 19.5"), "number of depths must be a positive integer, got 19.5"),
        (_cam_with({}, depth="425 2.5 0 900"), "number of depths must be a positive integer, got 0"),
        (_cam_with({}, depth="425"), "line 12: depth line must hold 2 to 4 numbers"),
        (_cam_with({}, depth="425 2.5 192 900 7"), "depth line must hold 2 to 4 numbers"),
        (_cam_with({}, depth="425 2.5\n7"), "line 13: unexpected content after the depth line: '7'"),
    ],
)
def test_read_cam_malformed(tmp_path, text, match):
    path = tmp_path / "00000007_cam.txt"
    path.write_text(text)
    _expect(path, match)


def test_read_cam_binary_file(tmp_path):
    path = tmp_path / "c.txt"
    path.write_bytes(b"\xff\xfe\x00\x01binary")
    _expect(path, "not a text file")


# --- pair.txt
def test_pair_round_trip_and_layout(tmp_path):
    pairs = {5: [(9, 1234.5), (2, 0.25)], 9: [(5, 1234.5)], 2: [], 40: [(2, 3.0), (5, 1e-7), (9, 2.0)]}
    write_pair(tmp_path / "pair.txt", pairs)
    assert read_pair(tmp_path / "pair.txt") == pairs
    assert list(read_pair(tmp_path / "pair.txt")) == [5, 9, 2, 40]  # file order
    lines = (tmp_path / "pair.txt").read_text().split("\n")
    assert lines[:5] == ["4", "5", "2 9 1234.5 2 0.25", "9", "1 5 1234.5"]
    # the reference reads source ids as split()[1::2]
    assert [int(t) for t in lines[2].split()[1::2]] == [9, 2]


def test_read_pair_quirks(tmp_path):
    text = "3  \n10\n4 11 2283.53 3 1000 27 5.0 1 0.5   \n\n3\n1 10 7\n27\n0"  # no final newline
    (tmp_path / "pair.txt").write_text(text.replace("\n", "\r\n"))
    assert read_pair(tmp_path / "pair.txt") == {
        10: [(11, 2283.53), (3, 1000.0), (27, 5.0), (1, 0.5)],
        3: [(10, 7.0)],
        27: [],
    }


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty file"),
        ("two\n0\n1 1 1.0\n", "line 1: expected an integer number of views on the first line, got 'two'"),
        ("3\n0\n1 1 1.0\n1\n1 0 1.0\n", "truncated: file ends after line 5, expected view 3 of 3"),
        ("1\n0\n1 1 1.0\n1\n1 0 1.0\n", "line 4: first line says 1 views, but more lines follow: '1'"),
        ("2\n0\n1\n1 0 1.0\n", "line 3: view 0: count says 1 sources, expected 3 numbers on the line, got 1"),
        ("2\n0 1\n1 1 1.0\n1\n1 0 1.0\n", "line 2: expected a single reference view id, got '0 1'"),
        ("2\nx\n1 1 1.0\n1\n1 0 1.0\n", "line 2: expected an integer reference view id, got 'x'"),
        ("2\n0\n1 a 1.0\n1\n1 0 1.0\n", "line 3: expected an integer source view id for view 0, got 'a'"),
        ("2\n0\n1 1 high\n1\n1 0 1.0\n", "line 3: non-numeric entry 'high' in the source scores of view 0"),
        ("2\n0\n2 1 1.0 3\n1\n1 0 1.0\n", "count says 2 sources, expected 5 numbers on the line, got 4"),
        ("2\n0\n1 1 1.0\n0\n1 1 1.0\n", "line 4: duplicate reference view 0 (first listed on line 2)"),
        ("1\n0\n2 0 1.0 1 2.0\n", "line 3: view 0 lists itself as a source"),
        ("1\n0\n2 1 1.0 1 2.0\n", "view 0 lists a source more than once"),
        ("1\n-4\n0\n", "expected a non-negative reference view id, got -4"),
    ],
)
def test_read_pair_malformed(tmp_path, text, match):
    path = tmp_path / "pair.txt"
    path.write_text(text)
    _expect(path, match, read_pair)


def test_check_pair_views(tmp_path):
    pairs = {0: [(1, 1.0), (7, 1.0)], 1: [(0, 1.0)]}
    check_pair_views(pairs, [0, 1, 7], tmp_path / "pair.txt")
    with pytest.raises(MVSFormatError) as info:
        check_pair_views(pairs, {0, 1}, tmp_path / "pair.txt", image_dir="scan1/images")
    assert str(info.value) == (
        f"{tmp_path / 'pair.txt'}: 1 listed view id(s) have no image file in "
        f"scan1/images: 7 (view 7 is used by reference view 0)"
    )
    with pytest.raises(MVSFormatError, match="2 listed view id.* 0, 7 "):
        check_pair_views(pairs, {1}, tmp_path / "pair.txt")


def test_write_pair_rejects_non_integer_ids(tmp_path):
    with pytest.raises(ValueError, match="pair.txt"):
        write_pair(tmp_path / "pair.txt", {0: [(1.5, 1.0)]})


# --- images
def test_image_round_trip_png_exact_and_rgb_order(tmp_path):
    rgb = np.random.default_rng(5).integers(0, 256, (13, 17, 3), dtype=np.uint8)
    rgb[0, 0] = (255, 0, 0)
    write_image(tmp_path / "sub" / "a.png", rgb)  # creates the folder
    np.testing.assert_array_equal(read_image(tmp_path / "sub" / "a.png"), rgb)
    assert tuple(cv2.imread(str(tmp_path / "sub" / "a.png"))[0, 0]) == (0, 0, 255)  # stored as BGR

    gray = rgb[..., 1].copy()
    write_image(tmp_path / "g.png", gray)
    np.testing.assert_array_equal(read_gray(tmp_path / "g.png"), gray)
    np.testing.assert_array_equal(read_image(tmp_path / "g.png"), np.repeat(gray[..., None], 3, axis=2))


def test_image_jpg_round_trip_is_close(tmp_path):
    y, x = np.mgrid[0:32, 0:48]
    rgb = np.stack([x * 5, y * 7, np.full_like(x, 128)], axis=-1).astype(np.uint8)
    write_image(tmp_path / "a.jpg", rgb)
    assert (tmp_path / "a.jpg").read_bytes()[:2] == b"\xff\xd8"
    assert np.abs(read_image(tmp_path / "a.jpg").astype(int) - rgb).mean() < 3


def test_image_errors(tmp_path):
    (tmp_path / "bad.png").write_bytes(b"not an image at all")
    _expect(tmp_path / "bad.png", "cannot be decoded as an image", read_image)
    (tmp_path / "empty.png").write_bytes(b"")
    _expect(tmp_path / "empty.png", "empty file", read_gray)
    with pytest.raises(FileNotFoundError):
        read_image(tmp_path / "missing.png")
    with pytest.raises(ValueError, match="a.png: expected uint8"):
        write_image(tmp_path / "a.png", np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError, match="a.xyz: cannot encode"):
        write_image(tmp_path / "a.xyz", np.zeros((4, 4, 3), np.uint8))


# --- PLY points
_XYZ = "property float x\nproperty float y\nproperty float z\n"


def _ply(path: Path, fmt: str, count: int, properties: str, body: bytes, extra: str = "") -> Path:
    """A PLY file written by hand: header (``count`` vertices, then ``extra`` header lines), then ``body``."""
    header = (
        f"ply\nformat {fmt} 1.0\ncomment by hand\nelement vertex {count}\n{properties}{extra}end_header\n"
    )
    path.write_bytes(header.encode() + body)
    return path


def _open3d_points(path: Path) -> np.ndarray:
    return np.asarray(o3d.io.read_point_cloud(str(path), format="ply").points)


def test_ply_points_read_as_open3d_reads_them(tmp_path):
    from gcmvs.fusion import write_ply

    rng = np.random.default_rng(0)
    points = rng.normal(0, 300, (500, 3))
    # the fusion writer: float32 x, y, z + uchar colours, little-endian
    write_ply(tmp_path / "fused.ply", points, rng.integers(0, 256, (500, 3), dtype=np.uint8))
    got = read_ply_points(tmp_path / "fused.ply")
    assert got.dtype == np.float64 and got.shape == (500, 3)
    np.testing.assert_array_equal(got, points.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(got, _open3d_points(tmp_path / "fused.ply"))
    # open3d's own writers: binary double with normals, and ascii
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.normals = o3d.utility.Vector3dVector(rng.normal(size=(500, 3)))
    for ascii_ in (False, True):
        path = tmp_path / f"o3d_{ascii_}.ply"
        assert o3d.io.write_point_cloud(str(path), cloud, write_ascii=ascii_)
        np.testing.assert_array_equal(read_ply_points(path), _open3d_points(path))
    np.testing.assert_array_equal(read_ply_points(tmp_path / "o3d_False.ply"), points)
    # big-endian doubles, CRLF header, a face element after the vertices
    faces = b"".join(struct.pack(">Biii", 3, i, i + 1, i + 2) for i in range(10))
    face_header = "element face 10\nproperty list uchar int vertex_indices\n"
    for names in (("x", "y", "z", "red", "green", "blue"), ("intensity", "z", "y", "x")):
        record = np.dtype([(n, "u1" if n in ("red", "green", "blue") else ">f8") for n in names])
        body = np.zeros(500, record)
        body["x"], body["y"], body["z"] = points.T
        props = "".join(f"property {'double' if record[n].kind == 'f' else 'uchar'} {n}\n" for n in names)
        path = _ply(tmp_path / "be.ply", "binary_big_endian", 500, props, body.tobytes() + faces, face_header)
        head, data = path.read_bytes().split(b"end_header\n", 1)
        path.write_bytes(head.replace(b"\n", b"\r\n") + b"end_header\r\n" + data)
        header = read_ply_header(path)
        assert header.format == "binary_big_endian"
        assert [e.name for e in header.elements] == ["vertex", "face"]
        np.testing.assert_array_equal(read_ply_points(path), points)
        if names[0] == "x":  # open3d returns garbage (with a warning) when x, y, z are not first
            np.testing.assert_array_equal(read_ply_points(path), _open3d_points(path))


def _binary_xyz(points) -> bytes:
    return np.asarray(points, "<f4").tobytes()


@pytest.mark.parametrize("cut", ["mid-record", "record boundary", "header only", "one byte more"])
def test_ply_truncated_or_overlong_binary_is_refused(tmp_path, cut):
    body = _binary_xyz(np.ones((100, 3)))
    body = {
        "mid-record": body[:-5],
        "record boundary": body[:-12],
        "header only": b"",
        "one byte more": body + b"\0",
    }[cut]
    path = _ply(tmp_path / "cut.ply", "binary_little_endian", 100, _XYZ, body)
    size = path.stat().st_size
    with pytest.raises(
        MVSFormatError,
        match=rf"cut\.ply: point cloud: {size} bytes, but its header declares "
        rf"100 vertices of 12 bytes .*truncated or corrupt",
    ):
        read_ply_points(path)


def test_ply_header_count_larger_than_body_is_refused(tmp_path):
    # a binary body one vertex short of its header, and an ascii one: what an interrupted copy leaves
    path = _ply(tmp_path / "bin.ply", "binary_little_endian", 11, _XYZ, _binary_xyz(np.ones((10, 3))))
    with pytest.raises(MVSFormatError, match=r"bin\.ply: .*declares 11 vertices"):
        read_ply_points(path)
    lines = b"".join(b"%d 2.5 3\n" % i for i in range(8))
    path = _ply(tmp_path / "text.ply", "ascii", 10, _XYZ, lines)
    with pytest.raises(
        MVSFormatError,
        match=r"text\.ply: point cloud: truncated: its header declares 10 "
        r"vertices, the file holds 8",
    ):
        read_ply_points(path, "point cloud")
    # cut inside a line: the last vertex has two numbers
    path = _ply(tmp_path / "cut.ply", "ascii", 8, _XYZ, lines[:-3])
    with pytest.raises(MVSFormatError, match=r"cut\.ply: reconstruction: vertex data is not 3 numbers"):
        read_ply_points(path, "reconstruction")
    # the complete ascii file reads, blank lines and CRLF included
    path = _ply(tmp_path / "ok.ply", "ascii", 8, _XYZ, lines.replace(b"\n", b"\r\n") + b"\n\n")
    np.testing.assert_array_equal(read_ply_points(path), np.c_[np.arange(8), np.full(8, 2.5), np.full(8, 3)])


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_ply_non_finite_coordinates_are_refused(tmp_path, value):
    points = np.ones((50, 3))
    points[17, 1] = value
    path = _ply(tmp_path / "bin.ply", "binary_little_endian", 50, _XYZ, _binary_xyz(points))
    with pytest.raises(
        MVSFormatError,
        match=r"bin\.ply: point cloud: 1 of 50 vertices have NaN or infinite "
        r"coordinates \(the first is vertex 17\)",
    ):
        read_ply_points(path)
    text = "".join(f"{x} {y} {z}\n" for x, y, z in points).encode()  # 'nan', 'inf', '-inf'
    path = _ply(tmp_path / "text.ply", "ascii", 50, _XYZ, text)
    with pytest.raises(MVSFormatError, match=r"text\.ply: .*1 of 50 vertices have NaN or infinite"):
        read_ply_points(path)


@pytest.mark.parametrize(
    ("head", "line", "match"),
    [
        (b"solid ascii\n", None, "not a PLY file"),
        (
            b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n" + bytes(range(256)) * 300,
            None,
            "no 'end_header' line",
        ),
        (
            b"ply\nformat binary_little_endian 1.0\nelement vertex abc\nend_header\n",
            3,
            "unexpected PLY header line 'element vertex abc'",
        ),
        (
            b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty half x\nend_header\n",
            4,
            "bad PLY property line 'property half x'",
        ),
        (b"ply\nformat binary_middle_endian 1.0\nelement vertex 1\nend_header\n", 2, "unexpected"),
        (b"ply\nelement vertex 1\n" + _XYZ.encode() + b"end_header\n" + bytes(12), None, "no 'format' line"),
        (b"ply\n\x93\xff\x00garbage\nend_header\n", 2, "unexpected PLY header line"),
        (
            b"ply\nformat ascii 1.0\nelement vertex 0\n" + _XYZ.encode() + b"end_header\n",
            None,
            "has no points",
        ),
        (
            b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int v\nend_header\n3 0 1 2\n",
            None,
            "has no points",
        ),
        (
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
            None,
            "no x, y, z number properties",
        ),
        (
            b"ply\nformat binary_little_endian 1.0\nelement vertex 1\n"
            + _XYZ.encode()
            + b"property list uchar int n\nend_header\n"
            + bytes(14),
            None,
            "list properties",
        ),
    ],
)
def test_ply_bad_header_is_refused(tmp_path, head, line, match):
    path = tmp_path / "bad.ply"
    path.write_bytes(head)
    where = re.escape(str(path)) + ("" if line is None else f", line {line}")
    with pytest.raises(MVSFormatError, match=rf"^{where}: STL: .*{match}"):
        read_ply_points(path, "STL")


# --- atomic writes
def test_writers_are_atomic_and_leave_no_temporaries(tmp_path, monkeypatch):
    write_pfm(tmp_path / "d.pfm", np.ones((2, 2)))
    write_pfm(tmp_path / "d.pfm", np.full((2, 2), 2.0))  # overwrite
    assert read_pfm(tmp_path / "d.pfm")[0, 0] == 2.0

    def crash(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(io.os, "replace", crash)
    for write, path, data in (
        (write_pfm, "d.pfm", np.zeros((2, 2))),
        (write_pair, "pair.txt", {0: []}),
        (write_image, "i.png", np.zeros((2, 2), np.uint8)),
        (write_cam, "c.txt", _camera(np.random.default_rng(6), depth_min=1.0, depth_interval=0.1)),
    ):
        with pytest.raises(OSError, match="disk full"):
            write(tmp_path / path, data)
    assert read_pfm(tmp_path / "d.pfm")[0, 0] == 2.0  # the old file is intact
    assert sorted(os.listdir(tmp_path)) == ["d.pfm"]


# --- real files
@needs_real
def test_real_dtu_predictions():
    folder = REAL / "dtu_scan1_mvsnet_predictions"
    for v in range(3):
        depth = read_depth(folder / f"0000000{v}_init.pfm")
        assert depth.shape == (216, 288)
        assert 425 < depth.min() < 460 and 900 < depth.max() < 935  # inside the cam's range, view 0: 447-935
        prob = read_pfm(folder / f"0000000{v}_prob.pfm")
        assert prob.shape == (216, 288) and prob.min() >= 0 and 1.5 < prob.max() < 2.0
        cam = read_cam(folder / f"0000000{v}.txt")
        assert (cam.depth_min, cam.depth_interval, cam.depth_num, cam.depth_max) == (425.0, 2.0, 256, 1065.0)
        assert read_image(folder / f"0000000{v}.png").shape == (216, 288, 3)
    cam = read_cam(folder / "00000000.txt")
    np.testing.assert_allclose(cam.intrinsic[0], [527.6548, 0.0, 148.17929])
    assert cam.extrinsic[0, 3] == -191.02


def _consistent_fraction(folder: Path, a: int, b: int, flip: bool) -> float:
    """Fraction of view-a pixels whose depth, projected into view b, agrees with b's depth within 1 %."""
    da, db = (read_depth(folder / f"0000000{v}_init.pfm").astype(np.float64) for v in (a, b))
    if flip:
        da, db = da[::-1], db[::-1]
    ca, cb = read_cam(folder / f"0000000{a}.txt"), read_cam(folder / f"0000000{b}.txt")
    h, w = da.shape
    y, x = np.mgrid[0:h, 0:w]
    rays = np.linalg.inv(ca.intrinsic) @ np.stack([x.ravel(), y.ravel(), np.ones(h * w)])
    world = np.linalg.inv(ca.extrinsic) @ np.vstack([rays * da.ravel(), np.ones(h * w)])
    in_b = (cb.extrinsic @ world)[:3]
    uv = (cb.intrinsic @ in_b)[:2] / in_b[2]
    u, v = np.round(uv).astype(int)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    rel = np.abs(db[v[inside], u[inside]] - in_b[2, inside]) / in_b[2, inside]
    return float(np.count_nonzero(rel < 0.01)) / (h * w)


@needs_real
def test_real_dtu_geometry_is_consistent_across_views():
    """Real depth maps and cameras must agree: catches row order, K and extrinsic-direction errors."""
    folder = REAL / "dtu_scan1_mvsnet_predictions"
    for a, b in ((0, 1), (1, 2), (0, 2)):
        assert _consistent_fraction(folder, a, b, flip=False) > 0.4
        assert _consistent_fraction(folder, a, b, flip=True) < 0.1  # the check can fail


@needs_real
def test_real_colmap_cams_pair_and_images(tmp_path):
    folder = REAL / "colmap_object_8views"
    pairs = read_pair(folder / "pair.txt")
    assert sorted(pairs) == [0, 1, 11, 27, 28, 30, 33, 34]
    assert all(len(src) == 7 for src in pairs.values()) and pairs[0][0] == (28, 4371.498423)
    ids = [int(p.stem) for p in (folder / "images").glob("*.jpg")]
    check_pair_views(pairs, ids, folder / "pair.txt")
    with pytest.raises(MVSFormatError, match="view 27"):
        check_pair_views(pairs, [i for i in ids if i != 27], folder / "pair.txt")

    cam = read_cam(folder / "cams" / "00000000_cam.txt")
    assert (cam.depth_min, cam.depth_interval, cam.depth_max) == (4.336407, None, 8.482101)
    assert cam.intrinsic[0, 2] == 1200.0 and cam.intrinsic[1, 2] == 795.5
    for view in pairs:
        c = read_cam(folder / "cams" / f"{view:08d}_cam.txt")
        assert c.depth_max is not None and c.depth_max > c.depth_min
        write_cam(tmp_path / "c.txt", c)
        back = read_cam(tmp_path / "c.txt")
        np.testing.assert_array_equal(back.extrinsic, c.extrinsic)
        assert (back.depth_min, back.depth_max) == (c.depth_min, c.depth_max)
    assert read_image(folder / "images" / "00000000.jpg").shape == (1591, 2400, 3)
