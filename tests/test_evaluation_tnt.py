"""Tanks and Temples scoring: precision / recall / F at τ inside the crop volume, the ICP refinement, logs.

Float comparisons (error model): precision / recall / F are ratios of point counts, exact up to one
division (``pytest.approx`` defaults, rel 1e-6); poses are written as exact float64 text, and the ones
compared are float64 inverses of well-conditioned rigid transforms by two algorithms (~10 roundings at
|t| ≤ 10: ≲ 1e-14, within atol 1e-7; open3d's reader inverts once more, within atol 1e-6); the
known-answer scores (abs 2 points) are the crop geometry's sampling, not float error."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree

from gcmvs.evaluation.tnt import evaluate_tnt, read_crop, refine_alignment, write_log

TAU = 0.01


def _surface(spacing: float = 0.002, size: float = 0.4) -> np.ndarray:
    """A gently curved sheet z = 0.05 sin(5x) cos(3y) sampled on a grid (metres)."""
    x, y = np.meshgrid(np.arange(0, size, spacing), np.arange(0, size, spacing))
    return np.stack([x.ravel(), y.ravel(), 0.05 * np.sin(5 * x.ravel()) * np.cos(3 * y.ravel())], 1)


@pytest.fixture()
def crop(tmp_path):
    """Crop volume: the square [0.05, 0.35]^2 in x, y, any z in [-1, 1]."""
    path = tmp_path / "Scene.json"
    path.write_text(json.dumps({
        "class_name": "SelectionPolygonVolume", "version_major": 1, "version_minor": 0,
        "orthogonal_axis": "Z", "axis_min": -1.0, "axis_max": 1.0,
        "bounding_polygon": [[0.05, 0.05, 0], [0.35, 0.05, 0], [0.35, 0.35, 0], [0.05, 0.35, 0]]}))
    return read_crop(path)


def test_known_answers(crop):
    gt = _surface()
    assert evaluate_tnt(gt, gt, TAU, crop)["fscore"] == pytest.approx(1.0)
    near = evaluate_tnt(gt + [0, 0, 0.5 * TAU], gt, TAU, crop)
    assert near["precision"] == pytest.approx(1.0) and near["recall"] == pytest.approx(1.0)
    far = evaluate_tnt(gt + [0, 0, 3 * TAU], gt, TAU, crop)
    assert far["precision"] < 0.02 and far["fscore"] < 0.02
    # outliers outside the crop volume are not scored; a NaN point is dropped and counted
    outside = np.vstack([gt, gt[:500] + [2.0, 0, 0], [[np.nan, 0, 0]]])
    result = evaluate_tnt(outside, gt, TAU, crop)
    assert result["fscore"] == pytest.approx(1.0) and result["n_nan_dropped"] == 1
    # half of the reconstruction's area missing: recall about the remaining share, precision intact
    half = gt[gt[:, 0] < 0.2]
    result = evaluate_tnt(half, gt, TAU, crop)
    assert result["precision"] == pytest.approx(1.0) and result["recall"] == pytest.approx(0.5, abs=0.05)


def test_matches_a_naive_kdtree_implementation(crop):
    rng = np.random.default_rng(0)
    gt = _surface()
    recon = gt + rng.normal(scale=0.6 * TAU, size=gt.shape)
    result = evaluate_tnt(recon, gt, TAU, crop)

    def prepared(points):
        cloud = crop.crop_point_cloud(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)))
        return np.asarray(cloud.voxel_down_sample(TAU / 2).points)

    r, g = prepared(recon), prepared(gt)
    precision = (cKDTree(g).query(r)[0] < TAU).mean()
    recall = (cKDTree(r).query(g)[0] < TAU).mean()
    assert result["precision"] == pytest.approx(precision) and result["recall"] == pytest.approx(recall)
    assert result["fscore"] == pytest.approx(2 * precision * recall / (precision + recall))
    assert 0.3 < precision < 1.0  # the noise makes it a real test


def test_icp_refinement_recovers_a_similarity(crop):
    gt = _surface()
    angle = np.deg2rad(3.0)  # a tilt about x: the sheet leaves the GT by up to 2 cm
    rot = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
    scale, shift = 1.03, np.array([0.004, -0.003, 0.015])
    recon = (gt @ rot.T) * scale + shift  # the reconstruction in a slightly different frame
    assert evaluate_tnt(recon, gt, TAU, crop)["fscore"] < 0.9
    transform = refine_alignment(recon, gt, TAU, crop, np.eye(4))
    assert evaluate_tnt(recon, gt, TAU, crop, transform)["fscore"] > 0.99


def test_bad_inputs(tmp_path, crop):
    with pytest.raises(FileNotFoundError, match="missing.json"):
        read_crop(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="nothing to score"):
        evaluate_tnt(_surface() + [5, 5, 0], _surface(), TAU, crop)


def test_log_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    extrinsics = []
    for _ in range(3):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        e = np.eye(4)
        e[:3, :3], e[:3, 3] = q * np.sign(np.linalg.det(q)), rng.normal(size=3)
        extrinsics.append(e)
    write_log(tmp_path / "Family.log", extrinsics)
    lines = (tmp_path / "Family.log").read_text().splitlines()
    assert len(lines) == 15 and lines[0].split()[:2] == ["0", "0"]
    pose = np.array([[float(v) for v in row.split()] for row in lines[6:10]])
    np.testing.assert_allclose(pose, np.linalg.inv(extrinsics[1]), atol=1e-7)  # camera-to-world


# --- python -m gcmvs.evaluate tnt
def _similarity(angle_deg: float, axis: np.ndarray, scale: float, shift) -> np.ndarray:
    """[4, 4] x -> scale * R x + shift, R the rotation about ``axis`` (Rodrigues, written out)."""
    a, k = np.deg2rad(angle_deg), np.asarray(axis, float) / np.linalg.norm(axis)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    transform = np.eye(4)
    transform[:3, :3] = scale * (np.eye(3) + np.sin(a) * cross + (1 - np.cos(a)) * cross @ cross)
    transform[:3, 3] = shift
    return transform


def _apply(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ transform[:3, :3].T + transform[:3, 3]


def _flat(spacing: float = 0.002, size: float = 0.4) -> np.ndarray:
    x, y = np.meshgrid(np.arange(0, size, spacing), np.arange(0, size, spacing))
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)


def _write_ply(path, points: np.ndarray) -> None:
    """A binary PLY of float32 x, y, z (the layout gcmvs.fusion writes, less the colours)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\nproperty float x\n"
              "property float y\nproperty float z\nend_header\n")
    path.write_bytes(header.encode() + np.asarray(points, "<f4").tobytes())


@pytest.fixture()
def tnt_gt(tmp_path, crop):
    """GT root with Barn and Meetingroom (τ = 0.01 both): the flat sheet z = 0, the crop fixture's volume and
    a similarity as the COLMAP -> GT alignment."""
    trans = _similarity(20.0, [1, 2, 3], 2.0, [1.0, -2.0, 3.0])
    for scene in ("Barn", "Meetingroom"):
        folder = tmp_path / "gt" / scene
        _write_ply(folder / f"{scene}.ply", _flat())
        folder.joinpath(f"{scene}.json").write_bytes((tmp_path / "Scene.json").read_bytes())
        np.savetxt(folder / f"{scene}_trans.txt", trans)
    return tmp_path / "gt", trans


def _write_recon(path, points_gt_frame: np.ndarray, trans: np.ndarray) -> None:
    """Write a reconstruction given in the GT frame as it would come out of MVS: in the COLMAP frame."""
    _write_ply(path, _apply(np.linalg.inv(trans), points_gt_frame))


def _evaluate(*args: str) -> None:
    from gcmvs.evaluate import main

    main(list(args))


def test_cli_scores_known_shifts(tnt_gt, tmp_path, capsys):
    import csv

    from gcmvs.evaluation.dtu import read_points

    gt_root, trans = tnt_gt
    gt = _flat()
    _write_recon(tmp_path / "fused" / "Barn.ply", gt + [0, 0, 0.5 * TAU], trans)
    # Meetingroom: the half x < 0.2 within τ, the other half 3τ above the GT
    step = gt + np.where(gt[:, :1] < 0.2, [0, 0, 0.5 * TAU], [0, 0, 3 * TAU])
    _write_recon(tmp_path / "fused" / "Meetingroom.ply", step, trans)
    _evaluate("tnt", "--recon", str(tmp_path / "fused"), "--gt", str(gt_root), "--out", str(tmp_path / "s"))
    out = capsys.readouterr().out
    assert "| Barn | 0.01 | 100.00 | 100.00 | 100.00 |" in out and "| mean |" in out
    table = list(csv.reader((tmp_path / "s" / "tnt_scores.csv").open()))
    assert table[0][:5] == ["scene", "tau", "precision_pct", "recall_pct", "fscore_pct"]
    assert [row[0] for row in table[1:]] == ["Barn", "Meetingroom", "mean"]
    barn, meeting, mean = ([float(v) for v in row[2:5]] for row in table[1:])
    assert barn == [100.0, 100.0, 100.0]
    # precision: the near half of the cropped square; recall: also the GT within sqrt(τ² - (τ/2)²) of the step
    crop_width = 0.3
    assert meeting[0] == pytest.approx(50.0, abs=2.0)
    assert meeting[1] == pytest.approx(100 * (0.15 + np.sqrt(0.75) * TAU) / crop_width, abs=2.0)
    np.testing.assert_allclose(mean, [(b + m) / 2 for b, m in zip(barn, meeting, strict=True)], atol=1e-3)
    # the same numbers as scoring the files in process with the alignment applied
    expected = evaluate_tnt(read_points(tmp_path / "fused" / "Meetingroom.ply"),
                            read_points(gt_root / "Meetingroom" / "Meetingroom.ply"), TAU,
                            read_crop(gt_root / "Meetingroom" / "Meetingroom.json"), trans)
    assert meeting[2] == pytest.approx(100 * expected["fscore"], abs=1e-4)
    assert int(table[2][5]) == expected["n_points"] and int(table[2][6]) == expected["n_gt"]
    assert (tmp_path / "s" / "tnt_scores.md").read_text().count("\n") == 5


def test_cli_refine_and_tau(tnt_gt, tmp_path, capsys):
    import csv

    gt_root, trans = tnt_gt
    # a reconstruction 2τ off the GT after the given alignment: only the ICP refinement brings it back
    _write_recon(tmp_path / "fused" / "Barn.ply", _flat() + [0, 0, 2 * TAU], trans)
    args = ("tnt", "--recon", str(tmp_path / "fused" / "*.ply"), "--gt", str(gt_root), "--scenes", "Barn")
    _evaluate(*args, "--out", str(tmp_path / "plain"))
    _evaluate(*args, "--out", str(tmp_path / "refined"), "--refine")
    _evaluate(*args, "--out", str(tmp_path / "loose"), "--tau", str(4 * TAU))
    capsys.readouterr()

    def fscore(out: str) -> float:
        return float(list(csv.reader((tmp_path / out / "tnt_scores.csv").open()))[1][4])

    assert fscore("plain") < 1.0 and fscore("refined") > 99.0 and fscore("loose") > 99.0


def test_cli_errors_name_the_file(tnt_gt, tmp_path, capsys):
    gt_root, trans = tnt_gt
    _write_recon(tmp_path / "fused" / "Barn.ply", _flat(), trans)
    _write_recon(tmp_path / "fused" / "Meetingroom.ply", _flat(), trans)
    (gt_root / "Meetingroom" / "Meetingroom_trans.txt").unlink()

    def fails(*args: str) -> str:
        with pytest.raises(SystemExit) as exit_info:
            _evaluate("tnt", "--recon", str(tmp_path / "fused"), "--gt", str(gt_root), "--out",
                      str(tmp_path / "s"), *args)
        err = capsys.readouterr().err
        assert exit_info.value.code == 1 and err.startswith("gcmvs.evaluate: error: ")
        assert err.strip().count("\n") == 0
        return err

    assert "Meetingroom_trans.txt: alignment (COLMAP -> GT) of Meetingroom not found" in fails()
    assert not (tmp_path / "s").exists()  # checked before the first scene is scored
    assert "Truck.ply" in fails("--scenes", "Truck")
    (tmp_path / "fused" / "Barn.ply").rename(tmp_path / "fused" / "Family.ply")
    assert "Family: no threshold known" in fails("--scenes", "Family")
    (gt_root / "Barn" / "Barn_trans.txt").write_text("1 0 0\n0 1 0\n")
    (tmp_path / "fused" / "Family.ply").rename(tmp_path / "fused" / "Barn.ply")
    assert "Barn_trans.txt: expected 4 rows of 4" in fails("--scenes", "Barn")


# --- python -m gcmvs.evaluate tnt-package
def _rigid(rng) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    e = np.eye(4)
    e[:3, :3], e[:3, 3] = q * np.sign(np.linalg.det(q)), rng.normal(size=3)
    return e


def _test_scene(folder, extrinsics) -> None:
    """A gcmvs.test scene folder as far as the log needs it: pair.txt and cams/."""
    from gcmvs.data.io import Camera, write_cam, write_pair

    n = len(extrinsics)
    write_pair(folder / "pair.txt", {v: [((v + 1) % n, 1.0)] for v in range(n)})
    k = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    for v, e in enumerate(extrinsics):
        write_cam(folder / "cams" / f"{v:08d}_cam.txt", Camera(e, k, depth_min=0.5, depth_max=5.0))


@pytest.fixture()
def submission_inputs(tmp_path):
    """Fused clouds of Family and Horse, their gcmvs.test folders (grouped and flat layouts) and cameras."""
    rng = np.random.default_rng(2)
    cams = {"Family": [_rigid(rng) for _ in range(4)], "Horse": [_rigid(rng) for _ in range(3)]}
    _test_scene(tmp_path / "depth" / "intermediate" / "Family", cams["Family"])
    _test_scene(tmp_path / "depth" / "Horse", cams["Horse"])
    for scene in cams:
        _write_ply(tmp_path / "fused" / f"{scene}.ply", rng.normal(size=(50, 3)))
    return tmp_path, cams


def _package(tmp_path, *args: str) -> None:
    _evaluate("tnt-package", "--fused", str(tmp_path / "fused"), "--depth", str(tmp_path / "depth"),
              "--out", str(tmp_path / "submission"), *args)


def _package_fails(tmp_path, capsys, *args: str) -> str:
    with pytest.raises(SystemExit) as exit_info:
        _package(tmp_path, *args)
    err = capsys.readouterr().err
    assert exit_info.value.code == 1 and err.strip().count("\n") == 0 and "Traceback" not in err
    return err


def test_package_round_trip(submission_inputs, capsys):
    tmp_path, cams = submission_inputs
    _package(tmp_path, "--scenes", "Family", "Horse")
    assert "Family: 50 points (written), 4 poses (written)" in capsys.readouterr().out
    sub = tmp_path / "submission"
    assert sorted(p.name for p in sub.iterdir()) == ["Family.log", "Family.ply", "Horse.log", "Horse.ply"]
    for scene, extrinsics in cams.items():
        assert (sub / f"{scene}.ply").read_bytes() == (tmp_path / "fused" / f"{scene}.ply").read_bytes()
        # open3d's reader gives back the extrinsics, in view order
        read = o3d.io.read_pinhole_camera_trajectory(str(sub / f"{scene}.log")).parameters
        np.testing.assert_allclose([p.extrinsic for p in read], extrinsics, atol=1e-6)
        # the toolbox's layout: 5 lines per view, a metadata line of integers, then camera-to-world rows
        lines = (sub / f"{scene}.log").read_text().splitlines()
        assert len(lines) == 5 * len(extrinsics)
        for v, e in enumerate(extrinsics):
            assert lines[5 * v].split() == [str(v), str(v), str(v + 1)]
            pose = np.array([[float(x) for x in row.split()] for row in lines[5 * v + 1:5 * v + 5]])
            np.testing.assert_allclose(pose, np.linalg.inv(e), atol=1e-7)
    # packaging again is a no-op
    _package(tmp_path, "--scenes", "Family", "Horse")
    assert "Horse: 50 points (unchanged), 3 poses (unchanged)" in capsys.readouterr().out


def test_package_refuses_to_overwrite(submission_inputs, capsys):
    tmp_path, _ = submission_inputs
    _package(tmp_path, "--scenes", "Family", "Horse")
    before = {p.name: p.read_bytes() for p in (tmp_path / "submission").iterdir()}
    _write_ply(tmp_path / "fused" / "Family.ply", np.ones((7, 3)))
    err = _package_fails(tmp_path, capsys, "--scenes", "Family", "Horse")
    assert "Family.ply already exist" in err and "--overwrite" in err and "Horse" not in err
    assert {p.name: p.read_bytes() for p in (tmp_path / "submission").iterdir()} == before
    _package(tmp_path, "--scenes", "Family", "Horse", "--overwrite")
    assert "Family: 7 points (written), 4 poses (unchanged)" in capsys.readouterr().out
    copied = (tmp_path / "submission" / "Family.ply").read_bytes()
    assert copied == (tmp_path / "fused" / "Family.ply").read_bytes()


def test_package_checks_the_inputs(submission_inputs, capsys):
    tmp_path, _ = submission_inputs
    # the whole set: every missing scene is named, nothing is written
    err = _package_fails(tmp_path, capsys)
    assert "12 of 14 scene(s) missing" in err and "no fused SCENE.ply for Francis, Lighthouse," in err
    assert "SCENE for Francis, Lighthouse," in err and err.count("Temple") == 2
    assert "Family" not in err and not (tmp_path / "submission").exists()
    assert "unknown Tanks and Temples scene 'Famly'" in _package_fails(tmp_path, capsys, "--scenes", "Famly")
    assert "6 of 8 scene(s) missing" in _package_fails(tmp_path, capsys, "--scenes", "intermediate")
    # a cloud without points, a truncated cloud
    _write_ply(tmp_path / "fused" / "Horse.ply", np.zeros((0, 3)))
    assert "Horse.ply: the PLY file has no points" in _package_fails(tmp_path, capsys, "--scenes", "Horse")
    _write_ply(tmp_path / "fused" / "Horse.ply", np.ones((5, 3)))
    data = (tmp_path / "fused" / "Horse.ply").read_bytes()
    (tmp_path / "fused" / "Horse.ply").write_bytes(data[:-4])
    assert "truncated" in _package_fails(tmp_path, capsys, "--scenes", "Horse")
    # a view without its camera, non-contiguous ids
    (tmp_path / "depth" / "intermediate" / "Family" / "cams" / "00000002_cam.txt").unlink()
    assert "00000002_cam.txt: camera of view 2" in _package_fails(tmp_path, capsys, "--scenes", "Family")
    from gcmvs.data.io import write_pair

    write_pair(tmp_path / "depth" / "Horse" / "pair.txt", {0: [(1, 1.0)], 1: [(0, 1.0)], 3: [(0, 1.0)]})
    (tmp_path / "fused" / "Horse.ply").write_bytes(data)
    assert "view ids are not 0..2" in _package_fails(tmp_path, capsys, "--scenes", "Horse")
