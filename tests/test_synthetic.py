"""Synthetic scene generator: the geometry of every layout read back through gcmvs.data.io, the DTU raw/crop
relation, view selection, determinism, lights and the DTU evaluation ground truth.

The reprojection check is a naive float64 numpy reference written here, independent of the project's geometry
code.

Float comparisons (error model): float64 results against float64 references round ~10–10³ times at
eps ≈ 2.2e-16 relative to O(1)–O(10³) magnitudes, ≲ 1e-13 relative, below the 1e-12 … 1e-9 tolerances
used; float32 comparisons carry their own comment.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
import scipy.io
from scipy.spatial import cKDTree

from gcmvs.data.io import read_cam, read_depth, read_gray, read_image, read_pair
from gcmvs.data.synthetic import Renderer, Scene, dtu_crop, generate, shade, synthetic_scene
from gcmvs.data.synthetic.cameras import look_at, raw_from_crop
from gcmvs.data.synthetic.scene import GROUND, Texture
from gcmvs.data.synthetic.viewselect import pair_scores, select_pairs, visibility

H, W = 64, 80  # DTU training size at s = 1/8 (raw 200 x 150)
VIEWS = 12  # > 10, so every pair list must have 10 entries
SEED = 3


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("synthetic")
    out = {}
    for fmt, views, (h, w) in [
        ("dtu", VIEWS, (H, W)),
        ("dtu_test", VIEWS, (H, W)),
        ("blendedmvs", VIEWS, (48, 64)),
        ("tnt", 6, (48, 64)),
    ]:
        out[fmt] = root / fmt
        generate(fmt, out[fmt], scenes=2, views=views, height=h, width=w, seed=SEED, progress=False)
    return out


# --- the naive reference ---------------------------------------------------------------------------------
def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples of ``img`` at (u, v) and whether all four neighbours exist and are > 0."""
    h, w = img.shape
    u0, v0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    ok = (u0 >= 0) & (v0 >= 0) & (u0 + 1 < w) & (v0 + 1 < h)
    u0, v0 = np.where(ok, u0, 0), np.where(ok, v0, 0)
    a, b = u - u0, v - v0
    c = [img[v0, u0], img[v0, u0 + 1], img[v0 + 1, u0], img[v0 + 1, u0 + 1]]
    ok &= np.all(np.stack(c) > 0, axis=0)
    val = (1 - a) * (1 - b) * c[0] + a * (1 - b) * c[1] + (1 - a) * b * c[2] + a * b * c[3]
    return val, ok


def _reproject(d_ref, k_ref, e_ref, d_src, k_src, e_src, occlusion_tol=0.03):
    """Forward-backward reprojection of the reference depth through the source depth (float64).

    Returns:
        pixel error [N] and relative depth error [N] on the N pixels visible in both views (valid reference
        depth, projection inside the source with valid bilinear neighbours, not occluded in the source), and
        the number of valid reference pixels.
    """
    d_ref, d_src = d_ref.astype(np.float64), d_src.astype(np.float64)
    y, x = np.nonzero(d_ref > 0)
    z = d_ref[y, x]
    pix = np.stack([x, y, np.ones_like(x)]).astype(np.float64)
    world = np.linalg.inv(e_ref) @ np.vstack([np.linalg.inv(k_ref) @ pix * z, np.ones_like(z)])
    cam_s = (e_src @ world)[:3]
    proj = k_src @ cam_s
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = proj[0] / proj[2], proj[1] / proj[2]
    front = cam_s[2] > 0
    u, v = np.where(front, u, -10), np.where(front, v, -10)
    d_s, ok = _bilinear(d_src, u, v)
    ok &= cam_s[2] <= d_s * (1 + occlusion_tol)
    back = np.linalg.inv(e_src) @ np.vstack(
        [np.linalg.inv(k_src) @ np.stack([u, v, np.ones_like(u)]) * d_s, np.ones_like(u)]
    )
    cam_r = (e_ref @ back)[:3]
    p = k_ref @ cam_r
    with np.errstate(divide="ignore", invalid="ignore"):
        err_px = np.hypot(p[0] / p[2] - x, p[1] / p[2] - y)
        err_rel = np.abs(cam_r[2] - z) / z
    return err_px[ok], err_rel[ok], len(z)


def _dtu_crop_depth(raw: np.ndarray, h: int, w: int) -> np.ndarray:
    half = cv2.resize(raw, (raw.shape[1] // 2, raw.shape[0] // 2), interpolation=cv2.INTER_NEAREST)
    top, left = (half.shape[0] - h) // 2, (half.shape[1] - w) // 2
    return half[top : top + h, left : left + w]


def _views_of(fmt: str, root: Path) -> tuple[dict, dict, callable]:
    """pair dict, {view: (depth, K, E)} loader and the layout's scene folder for scene 0, read through io."""
    if fmt == "dtu":
        pairs = read_pair(root / "Cameras" / "pair.txt")

        def view(v):
            cam = read_cam(root / "Cameras" / "train" / f"{v:08d}_cam.txt")
            raw = read_depth(root / "Depths_raw" / "scan1" / f"depth_map_{v:04d}.pfm")
            k = cam.intrinsic.copy()
            k[:2] *= 4  # the file K is for the quarter-size maps
            return _dtu_crop_depth(raw, H, W), k, cam.extrinsic
    elif fmt == "dtu_test":
        pairs = read_pair(root / "scan1" / "pair.txt")
        dtu_root = root.parent / "dtu"  # the training layout of the same seed: raw depth of the same scans

        def view(v):
            cam = read_cam(root / "scan1" / "cams" / f"{v:08d}_cam.txt")
            return (
                read_depth(dtu_root / "Depths_raw" / "scan1" / f"depth_map_{v:04d}.pfm"),
                cam.intrinsic,
                cam.extrinsic,
            )
    elif fmt == "blendedmvs":
        scene = root / (root / "training_list.txt").read_text().split()[0]
        pairs = read_pair(scene / "cams" / "pair.txt")

        def view(v):
            cam = read_cam(scene / "cams" / f"{v:08d}_cam.txt")
            return read_depth(scene / "rendered_depth_maps" / f"{v:08d}.pfm"), cam.intrinsic, cam.extrinsic
    else:  # Tanks and Temples has no depth: render the scene from the cameras read back
        scene = root / "intermediate" / "Family"
        pairs = read_pair(scene / "pair.txt")
        image = read_image(scene / "images" / "00000000.jpg")
        renderer = Renderer(synthetic_scene("tnt", SEED, 0, 6, 48, 64)[0])

        def view(v):
            cam = read_cam(scene / "cams_1" / f"{v:08d}_cam.txt", depth_line="min_max")
            depth = renderer.depth(cam.extrinsic, cam.intrinsic, *image.shape[:2])
            return depth, cam.intrinsic, cam.extrinsic

    return pairs, view


# --- tests --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["dtu", "dtu_test", "blendedmvs", "tnt"])
def test_reprojection_through_files(data, fmt):
    pairs, view = _views_of(fmt, data[fmt])
    d_ref, k_ref, e_ref = view(0)
    assert (d_ref > 0).mean() > 0.3
    for src, _ in pairs[0]:
        d_src, k_src, e_src = view(src)
        err_px, err_rel, n_valid = _reproject(d_ref, k_ref, e_ref, d_src, k_src, e_src)
        if src == pairs[0][0][0]:  # the best neighbour must share a good part of the view
            assert len(err_px) > 0.3 * n_valid
        if len(err_px) < 50:
            continue
        good = (err_px <= 1.0) & (err_rel <= 0.01)
        assert good.mean() >= 0.9, f"{fmt}: view 0 -> {src}: {good.mean():.1%} of co-visible pixels agree"


def test_reprojection_reference_catches_a_wrong_camera(data):
    """The check above is not vacuous: a camera with a transposed rotation fails it."""
    pairs, view = _views_of("blendedmvs", data["blendedmvs"])
    d_ref, k_ref, e_ref = view(0)
    d_src, k_src, e_src = view(pairs[0][0][0])
    bad = e_src.copy()
    bad[:3, :3] = bad[:3, :3].T
    err_px, err_rel, n_valid = _reproject(d_ref, k_ref, e_ref, d_src, k_src, bad)
    assert len(err_px) < 0.3 * n_valid or ((err_px <= 1) & (err_rel <= 0.01)).mean() < 0.5


def test_colours_agree_between_views(data):
    """Lambertian shading under one light: a surface point has the same colour in every view."""
    root = data["blendedmvs"]
    scene = root / (root / "training_list.txt").read_text().split()[0]
    pairs, view = _views_of("blendedmvs", root)
    d_ref, k_ref, e_ref = view(0)
    src = pairs[0][0][0]
    d_src, k_src, e_src = view(src)
    img_ref = read_image(scene / "blended_images" / "00000000.jpg").astype(np.float64)
    img_src = read_image(scene / "blended_images" / f"{src:08d}.jpg").astype(np.float64)
    y, x = np.nonzero(d_ref > 0)
    cam = (
        e_src
        @ np.linalg.inv(e_ref)
        @ np.vstack([np.linalg.inv(k_ref) @ np.stack([x, y, np.ones_like(x)]) * d_ref[y, x], np.ones_like(x)])
    )
    uvw = k_src @ cam[:3]
    u, v = np.rint(uvw[0] / uvw[2]).astype(int), np.rint(uvw[1] / uvw[2]).astype(int)
    inside = (u >= 0) & (u < d_src.shape[1]) & (v >= 0) & (v < d_src.shape[0])
    vis = inside.copy()
    vis[inside] = np.abs(d_src[v[inside], u[inside]] - uvw[2, inside]) < 0.005 * uvw[2, inside]
    diff = np.abs(img_ref[y[vis], x[vis]] - img_src[v[vis], u[vis]]).mean(axis=1)
    assert vis.sum() > 200
    assert np.median(diff) < 12  # textured, JPEG-compressed, nearest-pixel sampled
    shuffled = np.abs(img_ref[y[vis], x[vis]] - np.roll(img_src[v[vis], u[vis]], 97, axis=0)).mean(axis=1)
    assert np.median(shuffled) > 2 * np.median(diff)


def test_dtu_raw_depth_resizes_to_the_crop_render(data):
    """Nearest half-resize + centre crop of the raw PFM == a direct render with the cropped camera."""
    root = data["dtu"]
    scene, _ = synthetic_scene("dtu", SEED, 0, VIEWS, H, W)
    renderer = Renderer(scene)
    crop = dtu_crop(H, W)
    assert (crop.raw_width, crop.raw_height, crop.offset_xy) == (200, 150, (10, 5))
    for v in (0, 5):
        raw = read_depth(root / "Depths_raw" / "scan1" / f"depth_map_{v:04d}.pfm")
        assert raw.shape == (150, 200)
        cam = read_cam(root / "Cameras" / "train" / f"{v:08d}_cam.txt")
        k = cam.intrinsic.copy()
        k[:2] *= 4
        direct = renderer.depth(cam.extrinsic, k, H, W)
        assert (direct > 0).mean() > 0.3
        assert (_dtu_crop_depth(raw, H, W) == direct).mean() >= 0.99
        # the test-layout camera is the raw camera of the same view
        test_cam = read_cam(data["dtu_test"] / "scan1" / "cams" / f"{v:08d}_cam.txt")
        np.testing.assert_allclose(test_cam.intrinsic, raw_from_crop(k, crop.offset_xy), rtol=1e-12)
        np.testing.assert_allclose(test_cam.extrinsic, cam.extrinsic, rtol=0, atol=1e-12)
        visual = read_gray(root / "Depths_raw" / "scan1" / f"depth_visual_{v:04d}.png")
        np.testing.assert_array_equal(visual > 10, raw > 0)


def test_raw_from_crop_matches_cv2_nearest():
    """The K relation uses cv2.INTER_NEAREST's sampling positions: resized pixel x is raw pixel 2x."""
    raw = np.arange(150 * 200, dtype=np.float32).reshape(150, 200)
    crop = _dtu_crop_depth(raw, H, W)
    rows, cols = np.divmod(crop.astype(np.int64), 200)
    k_crop = np.array([[100.0, 0.0, 41.0], [0.0, 101.0, 30.0], [0.0, 0.0, 1.0]])
    k_raw = raw_from_crop(k_crop, dtu_crop(H, W).offset_xy)
    y, x = np.mgrid[0:H, 0:W]
    ray_crop = np.linalg.inv(k_crop) @ np.stack([x.ravel(), y.ravel(), np.ones(H * W)])
    ray_raw = np.linalg.inv(k_raw) @ np.stack([cols.ravel(), rows.ravel(), np.ones(H * W)])
    np.testing.assert_allclose(ray_raw, ray_crop, rtol=0, atol=1e-12)


def test_dtu_layout_files(data):
    root = data["dtu"]
    for scan in (1, 2):
        for v in range(VIEWS):
            folder = root / "Rectified" / f"scan{scan}_train"
            images = [read_image(folder / f"rect_{v + 1:03d}_{light}_r5000.png") for light in range(7)]
            assert {im.shape for im in images} == {(H, W, 3)}
    cam = read_cam(root / "Cameras" / "train" / "00000000_cam.txt")
    assert (cam.depth_min, cam.depth_interval, cam.depth_num, cam.depth_max) == (425.0, 2.5, None, None)
    # objects between ~450 and ~900 mm, like DTU (425 + 192 * 2.5 * 1.06 = 933.8)
    depth = np.stack(
        [read_depth(root / "Depths_raw" / "scan2" / f"depth_map_{v:04d}.pfm") for v in range(VIEWS)]
    )
    assert depth[depth > 0].min() > 450 and depth.max() < 950
    test_cam = read_cam(data["dtu_test"] / "scan2" / "cams" / "00000003_cam.txt")
    assert (test_cam.depth_min, test_cam.depth_interval, test_cam.depth_num, test_cam.depth_max) == (
        425.0,
        2.5,
        192,
        905.0,
    )
    assert read_image(data["dtu_test"] / "scan2" / "images" / "00000003.jpg").shape == (150, 200, 3)


def test_lights_differ_but_share_geometry(data):
    folder = data["dtu"] / "Rectified" / "scan1_train"
    images = np.stack([read_image(folder / f"rect_004_{light}_r5000.png") for light in range(7)]).astype(int)
    raw = read_depth(data["dtu"] / "Depths_raw" / "scan1" / "depth_map_0003.pfm")
    valid = _dtu_crop_depth(raw, H, W) > 0
    for light in range(7):
        # black exactly where nothing is hit
        np.testing.assert_array_equal(images[light].max(axis=-1) > 0, valid)
    for a in range(7):
        for b in range(a + 1, 7):
            assert np.abs(images[a] - images[b])[valid].mean() > 2, (a, b)
    # Lambertian: the colour ratio between two lights is the same for the three channels (albedo cancels)
    ratio = (images[0][valid] + 0.5) / (images[3][valid] + 0.5)
    bright = (images[0][valid] > 60).all(axis=1) & (images[3][valid] > 60).all(axis=1)
    spread = ratio[bright].max(axis=1) / ratio[bright].min(axis=1)
    assert np.median(spread) < 1.05


@pytest.mark.parametrize("fmt", ["dtu", "dtu_test", "blendedmvs", "tnt"])
def test_pair_files(data, fmt):
    root = data[fmt]
    files = {
        "dtu": [root / "Cameras" / "pair.txt"],
        "dtu_test": sorted(root.glob("scan*/pair.txt")),
        "blendedmvs": sorted(root.glob("*/cams/pair.txt")),
        "tnt": sorted(root.glob("*/*/pair.txt")),
    }[fmt]
    assert len(files) == (1 if fmt == "dtu" else 2)
    views = 6 if fmt == "tnt" else VIEWS
    for path in files:
        pairs = read_pair(path)
        assert sorted(pairs) == list(range(views))
        for ref, src in pairs.items():
            ids, scores = [s for s, _ in src], [c for _, c in src]
            assert len(ids) == min(10, views - 1)
            assert ref not in ids and len(set(ids)) == len(ids) and all(0 <= i < views for i in ids)
            assert scores == sorted(scores, reverse=True) and scores[0] > 0


def test_pair_scores_against_naive_loop():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(60, 3)) * 50
    centres = rng.normal(size=(5, 3)) * 100 + np.array([0, 0, 600])
    visible = rng.random((5, 60)) < 0.7
    expected = np.zeros((5, 5))
    for i in range(5):
        for j in range(5):
            if i == j:
                continue
            for p in range(60):
                if visible[i, p] and visible[j, p]:
                    a, b = centres[i] - points[p], centres[j] - points[p]
                    theta = np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))
                    sigma = 1.0 if theta <= 5.0 else 10.0
                    expected[i, j] += np.exp(-((theta - 5.0) ** 2) / (2 * sigma**2))
    scores = pair_scores(points, visible, centres)
    np.testing.assert_allclose(scores, expected, rtol=1e-10, atol=1e-12)
    pairs = select_pairs(scores, 3)
    for ref, src in pairs.items():
        assert [s for s, _ in src] == list(
            np.argsort(-np.where(np.arange(5) == ref, -np.inf, scores[ref]), kind="stable")[:3]
        )


def test_visibility_depth_test():
    ext = look_at(np.array([[0.0, -500.0, 0.0]]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    k = np.array([[[100.0, 0, 20], [0, 100.0, 15], [0, 0, 1]]])
    depth = np.full((1, 31, 41), 500.0)
    # on the depth surface, in front of it, outside the image
    pts = np.array([[0.0, 0.0, 0.0], [0.0, -100.0, 0.0], [0.0, 0.0, 1000.0]])
    np.testing.assert_array_equal(visibility(pts, ext, k, depth), [[True, False, False]])


def test_look_at_conventions():
    centres = np.array([[300.0, 0.0, 400.0], [0.0, -500.0, 100.0]])
    target = np.array([10.0, 20.0, 30.0])
    ext = look_at(centres, target, np.array([0.0, 0.0, 1.0]), roll=np.array([0.0, 0.1]))
    for e, c in zip(ext, centres, strict=True):
        r = e[:3, :3]
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) > 0
        np.testing.assert_allclose(e @ np.append(c, 1), [0, 0, 0, 1], atol=1e-9)
        t_cam = (e @ np.append(target, 1))[:3]
        np.testing.assert_allclose(t_cam[:2], 0, atol=1e-9)  # target on the optical axis, in front
        assert t_cam[2] > 0
    above = (ext[0] @ np.append(target + np.array([0, 0, 50.0]), 1))[:3]
    assert above[1] < 0  # world up is image up: y points down


def test_determinism(tmp_path):
    def files(root):
        return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    for seed, name in ((7, "a"), (7, "b"), (8, "c")):
        generate("tnt", tmp_path / name, scenes=1, views=3, height=32, width=48, seed=seed, progress=False)
    a, b, c = files(tmp_path / "a"), files(tmp_path / "b"), files(tmp_path / "c")
    assert a == b
    assert a.keys() == c.keys() and a != c


def test_blendedmvs_and_tnt_layouts(data):
    root = data["blendedmvs"]
    train = (root / "training_list.txt").read_text().split()
    val = (root / "validation_list.txt").read_text().split()
    assert len(train) == 1 and len(val) == 1
    assert set(train + val) == {p.name for p in root.iterdir() if p.is_dir()}
    for name in train + val:
        assert len(name) == 24 and int(name, 16) >= 0
        for v in range(VIEWS):
            cam = read_cam(root / name / "cams" / f"{v:08d}_cam.txt")
            depth = read_depth(root / name / "rendered_depth_maps" / f"{v:08d}.pfm")
            image = read_image(root / name / "blended_images" / f"{v:08d}.jpg")
            assert depth.shape == image.shape[:2] == (48, 64)
            assert cam.depth_num == 128
            assert cam.depth_interval == pytest.approx((cam.depth_max - cam.depth_min) / 128)
            assert cam.depth_min <= depth[depth > 0].min() and depth.max() <= cam.depth_max
    tnt = data["tnt"]
    assert sorted(p.relative_to(tnt).as_posix() for p in tnt.glob("*/*")) == [
        "advanced/Auditorium",
        "intermediate/Family",
    ]
    cam = read_cam(tnt / "advanced" / "Auditorium" / "cams_1" / "00000002_cam.txt", depth_line="min_max")
    assert cam.depth_interval is None and cam.depth_max > cam.depth_min


def test_dtu_eval_ground_truth(data):
    root = data["dtu_test"]
    scene, _ = synthetic_scene("dtu_test", SEED, 0, VIEWS, H, W)
    stl = np.asarray(o3d.io.read_point_cloud(str(root / "Points" / "stl" / "stl001_total.ply")).points)
    assert len(stl) > 1000
    obs = scipy.io.loadmat(root / "ObsMask" / "ObsMask1_10.mat")
    mask, bb, res = obs["ObsMask"], obs["BB"], float(obs["Res"].squeeze())
    assert mask.ndim == 3 and bb.shape == (2, 3) and obs["Res"].size == 1 and np.all(bb[0] < bb[1])
    np.testing.assert_array_equal(mask.shape, np.floor((bb[1] - bb[0]) / res).astype(int) + 1)
    idx = np.rint((stl - bb[0]) / res).astype(int)
    assert np.all((idx >= 0) & (idx < mask.shape)) and mask[tuple(idx.T)].all()  # every STL point is observed
    assert 0.01 < mask.mean() < 0.9
    # spacing ~ 0.2 mm / s (s = 1/8 here: 1.6 mm)
    nn = cKDTree(stl).query(stl, k=2)[0][:, 1]
    assert 0.3 * 1.6 < np.median(nn) < 1.5 * 1.6

    plane = scipy.io.loadmat(root / "ObsMask" / "Plane1.mat")["P"]
    assert plane.shape == (4, 1)
    side = lambda x: np.c_[x, np.ones(len(x))] @ plane[:, 0]  # noqa: E731
    ground = scene.vertices[np.unique(scene.triangles[scene.triangle_object == GROUND])]
    assert np.all(side(ground) < 0)
    for obj in range(1, len(scene.object_kinds)):
        verts = scene.vertices[np.unique(scene.triangles[scene.triangle_object == obj])]
        assert side(verts.mean(axis=0, keepdims=True))[0] > 0 and side(verts).max() > 15
    # both the objects and the table patch around them are scanned
    assert (side(stl) > 0).mean() > 0.2 and (side(stl) < 0).mean() > 0.2


def test_bad_sizes_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="multiple of 80"):
        generate("dtu", tmp_path, height=100, width=120, progress=False)
    with pytest.raises(ValueError, match="unknown format"):
        generate("eth3d", tmp_path, progress=False)


def test_cli_help_and_run(tmp_path):
    cli = [sys.executable, "-m", "gcmvs.data.synthetic"]
    run = subprocess.run([*cli, "--help"], capture_output=True, text=True)
    assert run.returncode == 0 and "--format" in run.stdout and "dtu_test" in run.stdout
    bad_size = ["--format", "dtu", "--out", str(tmp_path), "--width", "100", "--height", "80"]
    run = subprocess.run([*cli, *bad_size], capture_output=True, text=True)
    assert run.returncode == 2 and "multiple of 80" in run.stderr and "Traceback" not in run.stderr


def test_demo_reuses_only_complete_datasets(tmp_path, monkeypatch):
    from gcmvs import demo
    from gcmvs.data.cache import MARKER

    tiny = {"height": 64, "width": 80, "views": 3, "scenes": 1}
    monkeypatch.setattr(
        demo,
        "DEMO_DATASETS",
        {
            "dtu_train": {"fmt": "dtu", **tiny},
            "dtu_test": {"fmt": "dtu_test", **tiny},
            "blendedmvs": {"fmt": "blendedmvs", **tiny, "scenes": 2},
            "tnt": {"fmt": "tnt", **tiny},
        },
    )
    cache = tmp_path / "cache"
    folders = demo.prepare_datasets(cache)
    assert all((f / MARKER).is_file() for f in folders.values())
    assert not list(cache.glob(".*partial"))
    stamp = (folders["tnt"] / "intermediate" / "Family" / "pair.txt").stat().st_mtime_ns
    # a dataset without its marker (e.g. an interrupted run) is rebuilt; complete ones are reused
    (folders["blendedmvs"] / MARKER).unlink()
    (folders["blendedmvs"] / "stale.txt").write_text("half-written")
    demo.prepare_datasets(cache)
    assert (folders["tnt"] / "intermediate" / "Family" / "pair.txt").stat().st_mtime_ns == stamp
    assert (folders["blendedmvs"] / MARKER).is_file()
    assert not (folders["blendedmvs"] / "stale.txt").exists()

    preview = demo.write_preview(folders, tmp_path / "out" / "preview.png")
    image = read_image(preview)
    assert image.shape[0] > 300 and image.std() > 10


def _plane_scene(z: float) -> Scene:
    """A single 2 m square at height z (world), flat, normal +z."""
    g = 1000.0
    verts = np.array([[-g, -g, z], [g, -g, z], [g, g, z], [-g, g, z]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    return Scene(
        vertices=verts,
        triangles=tris,
        vertex_normals=np.zeros_like(verts),
        triangle_normals=np.tile([0.0, 0.0, 1.0], (2, 1)),
        triangle_object=np.zeros(2, np.int64),
        object_smooth=np.array([False]),
        object_kinds=("ground",),
        colours=np.full((1, 2, 3), 0.5, np.float32),
        texture=Texture(np.zeros((1, 3)), np.zeros(1), np.ones(1)),
        world_from_table=np.eye(4),
        unit=1.0,
        plane=np.array([0.0, 0.0, 1.0, -z]),
        ground_half_size=g,
    )


def test_render_gives_z_depth_through_integer_pixel_centres():
    """Known geometry: a camera 500 above a plane, looking straight down, sees z-depth 500 at every pixel (not
    the ray length), and the hit point of pixel (x, y) is K^-1 [x, y, 1] · 500 in the camera frame."""
    scene = _plane_scene(-20.0)
    centre, target = np.array([[30.0, 40.0, 480.0]]), np.array([30.0, 40.0, -20.0])
    ext = look_at(centre, target, np.array([0.0, 1.0, 0.0]))[0]
    k = np.array([[50.0, 0.0, 20.3], [0.0, 55.0, 14.7], [0.0, 0.0, 1.0]])
    hits = Renderer(scene).cast(ext, k, 30, 40)
    # Error model: open3d casts float32 rays at float32 triangles (eps ≈ 1.19e-7): the hit distance errs by ~4
    # roundings at |t| ≈ 500 and the z-depth by one more, ≲ 5·eps ≈ 6e-7 ≤ rtol 1e-6. The float32 hit point
    # rotated into the camera adds ~4: ≲ 1.1e-6·|X|, and the camera-frame coordinates of pixel (3, 29) are
    # ≥ |X|/4: ≤ 4.4e-6 ≤ rtol 1e-5.
    np.testing.assert_allclose(hits.depth, 500.0, rtol=1e-6)
    y, x = 29, 3
    cam = ext[:3, :3] @ hits.points[y, x] + ext[:3, 3]
    np.testing.assert_allclose(cam, np.linalg.inv(k) @ [x, y, 1.0] * 500.0, rtol=1e-5)
    # Lambert with the light along the normal and no ambient: the albedo itself
    image = shade(scene, hits, np.array([[0.0, 0.0, 1.0]]), ambient=0.0)[0]
    assert np.all(image == 128)
