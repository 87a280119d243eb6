"""Native Fusibile fusion (gcmvs.fusion.fusibile): against a per-pixel float64 transcription of fusibile's
kernel, on ground-truth depth, its edge cases, and bad input."""

from __future__ import annotations

import math
import re
import shutil

import numpy as np
import open3d as o3d
import pytest
import torch

from conftest import look_at
from gcmvs.data.errors import MVSFormatError
from gcmvs.data.io import read_cam, read_image, write_pair, write_pfm
from gcmvs.fusion import FUSIBILE_DEFAULTS, fuse_scene, fusibile_scene, fusibile_view
from gcmvs.fusion.__main__ import main as cli

GT_SPACING_MM = 0.2 * 640 / 160  # the generator's STL spacing at width 160


# ------------------------------------------------------------------------------------------------------------
# the naive transcription


def texture(img, u, v):
    """fusibile's ``tex2D`` at ``(u + 0.5, v + 0.5)``, linear filter, clamp addressing: bilinear with texel
    ``i`` at ``i``, taps past the last row / column repeat it. ``img`` is ``[H, W, C]``."""
    h, w = img.shape[:2]
    x0, y0 = math.floor(u), math.floor(v)
    a, b = u - x0, v - y0
    out = np.zeros(img.shape[2])
    for x, y, wt in (
        (x0, y0, (1 - a) * (1 - b)),
        (x0 + 1, y0, a * (1 - b)),
        (x0, y0 + 1, (1 - a) * b),
        (x0 + 1, y0 + 1, a * b),
    ):
        out += wt * img[min(max(y, 0), h - 1), min(max(x, 0), w - 1)]
    return out


def naive_fusibile(
    D, conf, images, K, E, *, prob_threshold, disp_thresh, num_consistent, normal_thresh, depth_min, depth_max
):
    """fusibile's kernel pixel by pixel in float64, on the wrapper's inputs (prob-filtered depth, fake
    normals, P = K·E[:3]). Returns ``{(view, pixel): (point, colour)}`` and the smallest distance of any
    decision's value from its threshold (disparity, image bounds, the truncation to a pixel)."""
    v_count, h, w = D.shape
    D = np.where(conf < prob_threshold, 0, D)
    normals = np.repeat((D > 0)[..., None] / np.sqrt(3), 3, axis=3)
    tex = np.concatenate((normals, D[..., None]), axis=3)  # [V, H, W, 4]: normal, depth
    P = K @ E[:, :3]
    M_inv = np.linalg.inv(P[:, :, :3])
    centres = np.stack([-e[:3, :3].T @ e[:3, 3] for e in E])
    f = K[0, 0, 0]
    out, margin = {}, np.inf
    for r in range(v_count):
        for y in range(h):
            for x in range(w):
                d = D[r, y, x]
                if not (d > 0 and depth_min <= d <= depth_max):
                    continue
                X = M_inv[r] @ (d * np.array([x, y, 1.0]) - P[r, :, 3])
                acc, n = X.copy(), 0
                for s in range(v_count):
                    if s == r:
                        continue
                    q = P[s] @ np.append(X, 1)
                    u, vv, z = q[0] / q[2], q[1] / q[2], q[2]
                    margin = min(margin, abs(u), abs(u - w), abs(vv), abs(vv - h))
                    if not (0 <= u < w and 0 <= vv < h):
                        continue
                    sample = texture(tex[s], u, vv)
                    d_s = sample[3]
                    B = np.linalg.norm(centres[r] - centres[s])
                    with np.errstate(divide="ignore", invalid="ignore"):
                        diff = abs(f * B / z - f * B / d_s)
                    margin = min(margin, abs(diff - disp_thresh))
                    dot = sample[:3] @ normals[r, y, x]
                    angle = 0.0 if dot > 1 else math.acos(dot)  # CUDA's acosf(>1) is NaN → 0
                    if not (diff < disp_thresh and angle < math.radians(normal_thresh)):
                        continue
                    margin = min(
                        margin, u - math.floor(u), math.ceil(u) - u, vv - math.floor(vv), math.ceil(vv) - vv
                    )
                    acc += M_inv[s] @ (d_s * np.array([int(u), int(vv), 1.0]) - P[s, :, 3])
                    n += 1
                if n >= num_consistent:
                    point = acc / (n + 1)
                    if np.all(point != 0):
                        out[r, y * w + x] = point, images[r, y, x]
    return out, margin


def plane_scene(seed, v=4, h=12, w=16, noise=2e-4):
    """``v`` cameras 1–2 units apart looking at a slanted plane 10 units away: depth with relative noise and
    holes, random confidence, random images. Disparities are ~2–3 px, so the noise is ~0.001 px of it."""
    rng = np.random.default_rng(seed)
    K = np.array([[20.0, 0, (w - 1) / 2 + rng.uniform(-1, 1)], [0, 21.0, (h - 1) / 2], [0, 0, 1]])
    centres = np.concatenate([np.zeros((1, 3)), rng.uniform(-1.5, 1.5, (v - 1, 3))])
    E = np.stack([look_at(c, np.array([0, 0, 10.0]) + rng.uniform(-0.3, 0.3, 3)) for c in centres])
    normal = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    offset = 10.0 * normal[2]
    D = np.zeros((v, h, w))
    ys, xs = np.mgrid[:h, :w]
    rays = np.linalg.inv(K) @ np.stack((xs.ravel(), ys.ravel(), np.ones(h * w)))  # camera rays, z = 1
    for i, (c, e) in enumerate(zip(centres, E, strict=True)):
        world = e[:3, :3].T @ rays  # depth d reaches c + d·world
        D[i] = ((offset - normal @ c) / (normal @ world)).reshape(h, w)
    D *= 1 + rng.normal(0, noise, D.shape)
    D *= rng.random(D.shape) > 0.1
    conf = rng.random(D.shape)
    images = rng.integers(0, 256, (v, h, w, 3), dtype=np.uint8)
    return D, conf, images, np.repeat(K[None], v, 0), E


def ours(D, conf, images, K, E, dtype=torch.float64, **params):
    """``{(view, pixel): (point, colour)}`` of fusibile_scene + fusibile_view."""
    params = {**FUSIBILE_DEFAULTS["dtu"], **params}
    scene = fusibile_scene(
        torch.from_numpy(D).to(dtype),
        torch.from_numpy(conf),
        torch.from_numpy(images),
        torch.from_numpy(K),
        torch.from_numpy(E),
        prob_threshold=params.pop("prob_threshold"),
        normal_thresh=params.pop("normal_thresh"),
    )
    out = {}
    for r in range(len(D)):
        kept, points, colours = fusibile_view(scene, r, band=37, **params)  # several bands per view
        assert kept.dtype == torch.int64 and points.dtype == dtype and colours.dtype == torch.uint8
        assert torch.all(kept[1:] > kept[:-1])  # row-major order
        for k, p, c in zip(kept.tolist(), points.numpy(), colours.numpy(), strict=True):
            out[r, k] = p, c
    return out


CASES = [  # (seed, thresholds): disparity tests that pass and fail; normal test active; prob filter
    (0, {"disp_thresh": 0.004, "num_consistent": 1}),
    (1, {"disp_thresh": 0.004, "num_consistent": 2, "prob_threshold": 0.3}),
    (2, {"disp_thresh": 0.003, "num_consistent": 1, "normal_thresh": 30.0}),
    (3, {"disp_thresh": 0.01, "num_consistent": 3, "depth_min": 9.9, "depth_max": 11.0}),
]


@pytest.mark.parametrize("tile", [64, 5])  # one tile; several, partial ones at the right and bottom
@pytest.mark.parametrize("seed, params", CASES)
def test_matches_naive_float64_transcription(seed, params, tile, monkeypatch):
    monkeypatch.setattr("gcmvs.fusion.fusibile.TILE", tile)
    D, conf, images, K, E = plane_scene(seed)
    want, margin = naive_fusibile(D, conf, images, K, E, **{**FUSIBILE_DEFAULTS["dtu"], **params})
    # Error model: float64 (eps 2.2e-16) through ~50 operations on values up to ~100 (pixel coordinates ×
    # depth, disparities) gives errors ~1e-12; no decision of the naive run is within 1e-8 of its threshold,
    # so both sides decide identically, and the points agree to 1e-9.
    assert margin > 1e-8
    got = ours(D, conf, images, K, E, **params)
    assert got.keys() == want.keys()
    assert 20 < len(want) < 0.9 * (D > 0).sum()  # some pixels kept, some not
    for key, (point, colour) in want.items():
        np.testing.assert_allclose(got[key][0], point, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(got[key][1], colour)


def test_float32_agrees_with_float64():
    D, conf, images, K, E = plane_scene(0, h=24, w=32)
    params = {"disp_thresh": 0.004, "num_consistent": 1}
    want, got = ours(D, conf, images, K, E, **params), ours(D, conf, images, K, E, torch.float32, **params)
    # float32 (eps 6e-8): disparities ~3 px carry errors ~1e-5 px, far below the 0.002 px noise, so a
    # decision differs only for values within ~1e-5 of a threshold: at most a few pixels. Points (~10 units)
    # carry ~1e-5 of rounding, plus up to one pixel's ray (0.5 units / (n + 1)) where float32 truncates a
    # source coordinate within ~1e-5 px of an integer to the other side — rare, so the median is tight.
    common = got.keys() & want.keys()
    assert len(got.keys() ^ want.keys()) <= 0.01 * len(want) and len(common) > 100
    err = np.array([np.abs(got[k][0] - want[k][0]).max() for k in common])
    assert np.median(err) < 1e-4 and np.mean(err > 1e-3) < 0.01


def test_edge_cases():
    D, conf, images, K, E = plane_scene(0)
    base = ours(D, conf, images, K, E, disp_thresh=0.004, num_consistent=1)
    assert base
    assert not ours(D, conf, images, K, E, disp_thresh=1e-12, num_consistent=1)  # disp_thresh → 0
    assert not ours(D, conf, images, K, E, num_consistent=len(D))  # more than the other views
    assert not ours(D, conf, images, K, E, depth_min=20.0)  # no reference depth in range

    # A view without overlap (looking away) adds nothing: the same cloud.
    far = np.concatenate((E, look_at(np.array([0, 0, 0.5]), np.array([0, 0, -10.0]))[None]))
    with_far = ours(
        np.concatenate((D, D[:1])),
        np.concatenate((conf, conf[:1])),
        np.concatenate((images, images[:1])),
        np.concatenate((K, K[:1])),
        far,
        disp_thresh=0.004,
        num_consistent=1,
    )
    assert with_far.keys() == base.keys()
    for key, (point, _) in base.items():
        np.testing.assert_allclose(with_far[key][0], point, rtol=0, atol=1e-12)  # same terms, same order

    # A probability threshold of 0 keeps every pixel with depth that passes the rest: with a loose disparity
    # threshold and one consistent view, every such pixel whose point lands in another view.
    loose = ours(D, np.zeros_like(conf), images, K, E, disp_thresh=1e3, num_consistent=1)
    loose_params = {**FUSIBILE_DEFAULTS["dtu"], "disp_thresh": 1e3, "num_consistent": 1}
    want, _ = naive_fusibile(D, np.zeros_like(conf), images, K, E, **loose_params)
    assert loose.keys() == want.keys() and len(want) > 0.8 * (D > 0).sum()


# ------------------------------------------------------------------------------------------------------------
# ground-truth depth of a synthetic DTU test scan


def test_gt_depth_fuses_to_gt_surface(gt_scan):
    from test_fusion import assert_covers_stl

    cloud = fuse_scene(gt_scan["folder"], "fusibile", "cpu", progress=False)
    assert cloud.points.dtype == np.float32 and cloud.colours.dtype == np.uint8
    assert list(cloud.kept) == sorted(cloud.kept) and min(cloud.kept.values()) > 0  # views by id

    # The first view's points come first, coloured by its image at their pixel (the point is the mean with
    # the consistent views' points, within a pixel of the reference's: rounding, not an exact pixel).
    cam = read_cam(gt_scan["folder"] / "cams" / "00000000_cam.txt")
    own = cloud.points[: cloud.kept[0]].T.astype(np.float64)
    uv = cam.intrinsic @ (cam.extrinsic[:3, :3] @ own + cam.extrinsic[:3, 3:])
    u, v = np.rint(uv[:2] / uv[2]).astype(int)
    image = read_image(gt_scan["folder"] / "images" / "00000000.jpg")
    inside = (u >= 0) & (u < image.shape[1]) & (v >= 0) & (v < image.shape[0])
    same = (cloud.colours[: cloud.kept[0]][inside] == image[v[inside], u[inside]]).all(1)
    assert inside.mean() > 0.99 and same.mean() > 0.5

    mesh = o3d.t.geometry.RaycastingScene()
    mesh.add_triangles(
        o3d.core.Tensor(gt_scan["scene"].vertices.astype(np.float32)),
        o3d.core.Tensor(gt_scan["scene"].triangles.astype(np.uint32)),
    )
    to_mesh = mesh.compute_distance(o3d.core.Tensor(cloud.points)).numpy()
    assert np.median(to_mesh) < 0.5 and np.percentile(to_mesh, 95) < 2 * GT_SPACING_MM

    assert_covers_stl(cloud.points, gt_scan["root"])


# ------------------------------------------------------------------------------------------------------------
# command line and bad input


@pytest.fixture
def small_scan(gt_scan, tmp_path):
    folder = tmp_path / "scan1"
    shutil.copytree(gt_scan["folder"], folder)
    return folder


def test_cli_defaults_and_output(small_scan, capsys):
    cli([str(small_scan), "--method", "fusibile", "--device", "cpu", "--quiet"])
    out = small_scan.parent / "fusibile_fusion" / "mvsnet001_l3.ply"
    cloud = fuse_scene(
        small_scan,
        "fusibile",
        "cpu",
        progress=False,
        prob_threshold=0.0,
        disp_thresh=0.09,
        num_consistent=2,
        normal_thresh=360.0,
    )
    assert len(o3d.io.read_point_cloud(str(out)).points) == len(cloud.points) > 0
    assert f"{len(cloud.points)} points" in capsys.readouterr().out
    assert not list(out.parent.glob(".*tmp"))  # written through a temporary file, then renamed

    strict = small_scan.parent / "strict.ply"
    cli(
        [
            str(small_scan),
            "--method",
            "fusibile",
            "--out",
            str(strict),
            "--disp-threshold",
            "0.02",
            "--num-consistent",
            "4",
            "--device",
            "cpu",
            "--quiet",
        ]
    )
    assert 0 < len(o3d.io.read_point_cloud(str(strict)).points) < len(cloud.points)


@pytest.mark.parametrize(
    "damage, message",
    [
        ("missing", r"images/00000003\.jpg: missing"),
        ("truncated", r"confidence/00000003\.pfm"),
        ("nan", r"confidence/00000003\.pfm: 1 non-finite confidence values"),
        ("nan_depth", r"depth_est/00000003\.pfm"),
    ],
)
def test_bad_input_is_one_line_naming_the_file(small_scan, capsys, damage, message):
    out = small_scan.parent / "out.ply"
    if damage == "missing":
        (small_scan / "images" / "00000003.jpg").unlink()
    elif damage == "truncated":
        path = small_scan / "confidence" / "00000003.pfm"
        path.write_bytes(path.read_bytes()[:1000])
    else:
        name = "confidence" if damage == "nan" else "depth_est"
        values = np.ones((300, 400), np.float32)
        values[5, 7] = np.nan
        write_pfm(small_scan / name / "00000003.pfm", values)
    with pytest.raises(SystemExit) as exit_info:
        cli([str(small_scan), "--method", "fusibile", "--out", str(out), "--device", "cpu", "--quiet"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 1 and len(err.strip().splitlines()) == 1
    assert re.search(message, err), err
    assert not out.exists() and not list(small_scan.parent.glob(".*tmp"))


def test_source_only_views_and_unknown_parameters(small_scan):
    # A view pair.txt lists only as a source is a reference for fusibile too: it needs its image.
    write_pair(small_scan / "pair.txt", {0: [(1, 1.0), (2, 1.0)], 1: [(0, 1.0)]})
    cloud = fuse_scene(small_scan, "fusibile", "cpu", progress=False)
    assert list(cloud.kept) == [0, 1, 2]
    with pytest.raises(TypeError, match="unknown parameter.*thres_view"):
        fuse_scene(small_scan, "fusibile", thres_view=3)
    with pytest.raises(ValueError, match="fusibile fusion: unknown dataset 'eth3d'"):
        fuse_scene(small_scan, "fusibile", dataset="eth3d")
    write_pfm(small_scan / "depth_est" / "00000001.pfm", np.ones((150, 200), np.float32))
    with pytest.raises(MVSFormatError, match=r"depth_est/00000001\.pfm: the depth map is 200x150"):
        fuse_scene(small_scan, "fusibile", "cpu", progress=False)
