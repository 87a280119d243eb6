"""Tanks and Temples scoring: precision / recall / F at τ inside the crop volume, the ICP refinement, logs.

Float comparisons (error model): precision / recall / F are ratios of point counts, exact up to one
division (``pytest.approx`` defaults, rel 1e-6); poses are written as exact float64 text, and the ones
compared are float64 inverses of well-conditioned rigid transforms by two algorithms (~10 roundings at
|t| ≤ 10: ≲ 1e-14, within atol 1e-7; open3d's reader inverts once more, within atol 1e-6); the
known-answer scores (abs 2 points) are the crop geometry's sampling, not float error."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
from benchmarks.bench_tnt import apply_transform, similarity
from scipy.spatial import cKDTree

from cli_inputs import write_square_crop
from gcmvs.evaluation.tnt import evaluate_tnt, read_crop, refine_alignment, write_log

TAU = 0.01


def _surface(spacing: float = 0.002, size: float = 0.4) -> np.ndarray:
    """A gently curved sheet z = 0.05 sin(5x) cos(3y) sampled on a grid (metres)."""
    x, y = np.meshgrid(np.arange(0, size, spacing), np.arange(0, size, spacing))
    return np.stack([x.ravel(), y.ravel(), 0.05 * np.sin(5 * x.ravel()) * np.cos(3 * y.ravel())], 1)


@pytest.fixture()
def crop(tmp_path):
    """Crop volume: the square [0.05, 0.35]^2 in x, y, any z in [-1, 1]."""
    return read_crop(write_square_crop(tmp_path / "Scene.json"))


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


def _flat(spacing: float = 0.002, size: float = 0.4) -> np.ndarray:
    x, y = np.meshgrid(np.arange(0, size, spacing), np.arange(0, size, spacing))
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)


def _write_ply(path, points: np.ndarray) -> None:
    """A binary PLY of float32 x, y, z (the layout gcmvs.fusion writes, less the colours)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\nproperty float x\n"
        "property float y\nproperty float z\nend_header\n"
    )
    path.write_bytes(header.encode() + np.asarray(points, "<f4").tobytes())


@pytest.fixture()
def tnt_gt(tmp_path, crop):
    """GT root with Barn and Meetingroom (τ = 0.01 both): the flat sheet z = 0, the crop fixture's volume and
    a similarity as the COLMAP -> GT alignment."""
    trans = similarity(20.0, [1, 2, 3], 2.0, [1.0, -2.0, 3.0])
    for scene in ("Barn", "Meetingroom"):
        folder = tmp_path / "gt" / scene
        _write_ply(folder / f"{scene}.ply", _flat())
        folder.joinpath(f"{scene}.json").write_bytes((tmp_path / "Scene.json").read_bytes())
        np.savetxt(folder / f"{scene}_trans.txt", trans)
    return tmp_path / "gt", trans


def _write_recon(path, points_gt_frame: np.ndarray, trans: np.ndarray) -> None:
    """Write a reconstruction given in the GT frame as it would come out of MVS: in the COLMAP frame."""
    _write_ply(path, apply_transform(np.linalg.inv(trans), points_gt_frame))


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
    expected = evaluate_tnt(
        read_points(tmp_path / "fused" / "Meetingroom.ply"),
        read_points(gt_root / "Meetingroom" / "Meetingroom.ply"),
        TAU,
        read_crop(gt_root / "Meetingroom" / "Meetingroom.json"),
        trans,
    )
    assert meeting[2] == pytest.approx(100 * expected["fscore"], abs=1e-4)
    assert int(table[2][5]) == expected["n_points"] and int(table[2][6]) == expected["n_gt"]
    markdown = (tmp_path / "s" / "tnt_scores.md").read_text()
    assert markdown.count("\n| ") == 4 and "(PR_Meetingroom_@d_th_0_0100.png)" in markdown
    assert "transform" not in markdown and not list((tmp_path / "s").glob("*_refined_trans.txt"))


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
            _evaluate(
                "tnt",
                "--recon",
                str(tmp_path / "fused"),
                "--gt",
                str(gt_root),
                "--out",
                str(tmp_path / "s"),
                *args,
            )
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
    _evaluate(
        "tnt-package",
        "--fused",
        str(tmp_path / "fused"),
        "--depth",
        str(tmp_path / "depth"),
        "--out",
        str(tmp_path / "submission"),
        *args,
    )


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
            pose = np.array([[float(x) for x in row.split()] for row in lines[5 * v + 1 : 5 * v + 5]])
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


# --- the toolbox's refinement, trajectory alignment and layout (issue 19)
def _naive_icp(source, target, threshold: float) -> tuple[np.ndarray, int]:
    """open3d ICP (point-to-point with scaling) one iteration at a time, stopped by hand as the toolbox's
    ``ICPConvergenceCriteria(1e-6, 20)`` reads: relative fitness 1e-6, relative RMSE 20, at most 30."""
    reg = o3d.pipelines.registration
    estimation = reg.TransformationEstimationPointToPoint(True)
    transform, iterations = np.eye(4), 0
    before = reg.evaluate_registration(source, target, threshold, transform)
    while iterations < 30:
        after = reg.registration_icp(
            source, target, threshold, transform, estimation, reg.ICPConvergenceCriteria(max_iteration=1)
        )
        transform, iterations = np.asarray(after.transformation), iterations + 1
        if abs(after.fitness - before.fitness) < 1e-6 and abs(after.inlier_rmse - before.inlier_rmse) < 20:
            break
        before = after
    return transform, iterations


def _naive_refinement(points, gt, tau, crop, init, icp) -> tuple[np.ndarray, list[int]]:
    """The toolbox's three steps composed from open3d calls: move, crop, downsample the reconstruction, crop
    and downsample the GT, ICP from the identity, chain (the clouds here are far below the 4e6-point cap)."""
    transform, counts = init, []
    for voxel, threshold in ((tau, 80 * tau), (tau / 2, 20 * tau), (None, 2 * tau)):
        source = crop.crop_point_cloud(
            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).transform(transform)
        )
        target = crop.crop_point_cloud(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(gt)))
        if voxel is not None:
            source, target = source.voxel_down_sample(voxel), target.voxel_down_sample(voxel)
        step, count = icp(source, target, threshold)
        transform, counts = step @ transform, counts + [count]
    return transform, counts


def test_refinement_stops_as_the_toolbox_does(crop):
    gt = _surface(spacing=0.004)
    recon = apply_transform(similarity(3.0, [1, 0.3, 0], 1.03, [0.004, -0.003, 0.015]), gt)
    ours = refine_alignment(recon, gt, TAU, crop, np.eye(4))
    naive, counts = _naive_refinement(recon, gt, TAU, crop, np.eye(4), _naive_icp)
    # float64 transforms of magnitude ~1 after ≤ 90 iterations of the same correspondences: open3d moves its
    # copy of the cloud step by step, the loop above moves the original by the product (rounding ~1e-15 per
    # step); 1e-9 leaves room and is far below the 1e-4 the steps differ by below
    np.testing.assert_allclose(ours, naive, atol=1e-9)
    # every point lies within 80τ of the sheet: the first step's fitness is 1 throughout, so the rule stops it
    # after one iteration; a fixed 20 iterations moves on and ends elsewhere
    assert counts[0] == 1 and counts != [20, 20, 20]
    reg = o3d.pipelines.registration

    def fixed_20(source, target, threshold):
        result = reg.registration_icp(
            source,
            target,
            threshold,
            np.eye(4),
            reg.TransformationEstimationPointToPoint(True),
            reg.ICPConvergenceCriteria(max_iteration=20),
        )
        return np.asarray(result.transformation), 20

    fixed, _ = _naive_refinement(recon, gt, TAU, crop, np.eye(4), fixed_20)
    assert np.abs(fixed - naive).max() > 1e-4


def _poses(centres: np.ndarray, rng) -> np.ndarray:
    """[K, 4, 4] camera-to-world poses with random rotations at ``centres``."""
    poses = np.tile(np.eye(4), (len(centres), 1, 1))
    for pose, centre in zip(poses, centres, strict=True):
        pose[:3, :3], pose[:3, 3] = _rigid(rng)[:3, :3], centre
    return poses


def test_trajectory_alignment(tmp_path):
    from gcmvs.evaluation.tnt import align_trajectory, read_log

    rng = np.random.default_rng(3)
    gt_trans = similarity(20.0, [1, 2, 3], 2.0, [1.0, -2.0, 3.0])
    reference = _poses(rng.uniform(-3, 3, (40, 3)), rng)
    # a reconstruction in the COLMAP frame with the reference cameras: X_trans.txt itself comes back. Every
    # 6-point sample fits the same similarity exactly; float64 Umeyama on coordinates ~10 leaves ~1e-13
    np.testing.assert_allclose(align_trajectory(reference, reference, gt_trans), gt_trans, atol=1e-9)
    # read_log gives back what write_log wrote: open3d writes 8 decimals, so each entry is off by ≤ 5e-9
    write_log(tmp_path / "Barn.log", list(np.linalg.inv(reference)))
    np.testing.assert_allclose(read_log(tmp_path / "Barn.log"), reference, rtol=0, atol=5.01e-9)
    # a user's own SfM: another frame, 2 mm noise, five cameras 1 m off (RANSAC rejects them)
    own = similarity(-50.0, [0, 1, 1], 0.3, [5.0, 0.0, -1.0])
    centres = apply_transform(own, reference[:, :3, 3]) + rng.normal(0, 0.002 * 0.3, (40, 3))
    centres[:5] += 0.3 * np.array([1.0, 0, 0])
    aligned = align_trajectory(_poses(centres, rng), reference, gt_trans)
    expected = gt_trans @ np.linalg.inv(own)
    probe = rng.uniform(-3, 3, (100, 3))  # the alignment's error over the scene, GT units (m)
    assert np.abs(apply_transform(aligned, probe) - apply_transform(expected, probe)).max() < 0.03
    # logs of every video frame (> 1600 poses): the mapping picks the reference's frames
    video = np.tile(np.eye(4), (1700, 1, 1))
    frames = rng.choice(1700, 40, replace=False)
    video[frames] = reference
    np.testing.assert_allclose(
        align_trajectory(video, reference, gt_trans, mapping=frames), gt_trans, atol=1e-9
    )
    with pytest.raises(ValueError, match="no frame mapping"):
        align_trajectory(video, reference, gt_trans)
    with pytest.raises(ValueError, match="the log has 39 poses, the reference trajectory 40"):
        align_trajectory(reference[:39], reference, gt_trans)


def test_cli_official_layout_and_names(tnt_gt, tmp_path, capsys):
    import csv
    import os

    gt_root, trans = tnt_gt
    _write_recon(tmp_path / "fused" / "Barn.ply", _flat() + [0, 0, 0.5 * TAU], trans)
    _write_recon(tmp_path / "mine.ply", _flat() + [0, 0, 2 * TAU], trans)

    def fscore(*args: str) -> float:
        _evaluate("tnt", "--out", str(tmp_path / "s"), *args)
        capsys.readouterr()
        return float(list(csv.reader((tmp_path / "s" / "tnt_scores.csv").open()))[1][4])

    # --gt as the scene folder (the toolbox's --dataset-dir) or its parent; --recon one file or a folder
    assert fscore("--recon", str(tmp_path / "fused"), "--gt", str(gt_root)) == 100.0
    assert fscore("--recon", str(tmp_path / "fused" / "Barn.ply"), "--gt", str(gt_root / "Barn")) == 100.0
    # one file of any name, its scene named by --scene (or by the --gt scene folder)
    mine = fscore("--recon", str(tmp_path / "mine.ply"), "--scene", "Barn", "--gt", str(gt_root))
    assert mine < 100.0
    assert fscore("--recon", str(tmp_path / "mine.ply"), "--gt", str(gt_root / "Barn")) == mine

    def fails(*args: str) -> str:
        with pytest.raises(SystemExit) as exit_info:
            _evaluate("tnt", "--out", str(tmp_path / "bad"), *args)
        err = capsys.readouterr().err
        assert exit_info.value.code == 1 and err.strip().count("\n") == 0 and "Traceback" not in err
        return err

    # the GT scored against itself: --recon at the GT folder, or a hard link to the GT file
    err = fails("--recon", str(gt_root / "Barn"), "--gt", str(gt_root))
    assert "is the ground-truth file" in err and "Barn.ply" in err
    os.link(gt_root / "Barn" / "Barn.ply", tmp_path / "linked.ply")
    assert "is the ground-truth file" in fails(
        "--recon", str(tmp_path / "linked.ply"), "--scene", "Barn", "--gt", str(gt_root)
    )
    # names not found: what was looked for, and what is there
    err = fails("--recon", str(tmp_path / "fused"), "--gt", str(gt_root), "--scenes", "Truck")
    assert "looked for Truck.ply; found Barn.ply" in err
    err = fails("--recon", str(tmp_path / "mine.ply"), "--scene", "Truck", "--gt", str(gt_root))
    assert "looked for Truck/Truck.ply" in err and "scene folders there: Barn, Meetingroom" in err
    assert not (tmp_path / "bad").exists()


def test_cli_outputs_curves_and_transform(tnt_gt, tmp_path, capsys):
    from gcmvs.evaluation.dtu import read_points
    from gcmvs.evaluation.tnt import tnt_distances

    gt_root, trans = tnt_gt
    rng = np.random.default_rng(4)
    recon = _flat() + [0, 0, 2 * TAU] + rng.normal(0, 0.5 * TAU, _flat().shape)
    _write_recon(tmp_path / "fused" / "Barn.ply", recon, trans)
    _evaluate(
        "tnt",
        "--recon",
        str(tmp_path / "fused"),
        "--gt",
        str(gt_root),
        "--scene",
        "Barn",
        "--refine",
        "--out",
        str(tmp_path / "s"),
    )
    capsys.readouterr()
    out = tmp_path / "s"
    refined = np.loadtxt(out / "Barn_refined_trans.txt")
    assert np.abs(refined - trans).max() > 1e-3  # the ICP moved it
    # the command's refinement is the toolbox's steps transcribed one ICP iteration at a time (tolerance as in
    # test_refinement_stops_as_the_toolbox_does; the transform is written with 18 significant digits)
    points, gt = read_points(tmp_path / "fused" / "Barn.ply"), read_points(gt_root / "Barn" / "Barn.ply")
    crop = read_crop(gt_root / "Barn" / "Barn.json")
    naive, _ = _naive_refinement(points, gt, TAU, crop, trans, _naive_icp)
    np.testing.assert_allclose(refined, naive, atol=1e-9)
    markdown = (out / "tnt_scores.md").read_text()
    assert "[transform](Barn_refined_trans.txt) (_trans.txt, ICP-refined)" in markdown
    assert (out / "PR_Barn_@d_th_0_0100.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the curves against a loop over the distance steps k τ/100 (k = 1 .. 499, the toolbox's bins), from
    # distances recomputed with the written transform; no distance sits within float error of a bin edge
    # for this noise, so the share below each edge is exact
    d_recon, d_gt, _ = tnt_distances(points, gt, TAU, crop, refined)
    for name, d in (("precision", d_recon), ("recall", d_gt)):
        written = np.loadtxt(out / f"Barn.{name}.txt")
        assert len(written) == 499
        naive = [np.mean(d < k * TAU / 100) for k in range(1, 500)]
        np.testing.assert_allclose(written, naive, atol=1e-12)
    # the CSV's precision is the curve at τ
    assert np.mean(d_recon < TAU) == pytest.approx(np.loadtxt(out / "Barn.precision.txt")[99])


def test_cli_trajectory_alignment_of_an_own_sfm(tnt_gt, tmp_path, capsys):
    import csv

    gt_root, trans = tnt_gt
    rng = np.random.default_rng(5)
    reference = _poses(rng.uniform(-1, 1, (30, 3)), rng)
    write_log(gt_root / "Barn" / "Barn_COLMAP_SfM.log", list(np.linalg.inv(reference)))
    # the user's SfM frame: another similarity of the COLMAP frame; cameras and points both in it
    own = similarity(40.0, [1, 0, 1], 0.5, [0.2, 0.3, -0.1])
    user = reference.copy()
    user[:, :3, 3] = apply_transform(own, reference[:, :3, 3])
    write_log(tmp_path / "Barn.log", list(np.linalg.inv(user)))
    colmap = apply_transform(np.linalg.inv(trans), _flat())
    _write_ply(tmp_path / "fused" / "Barn.ply", apply_transform(own, colmap))
    args = (
        "tnt",
        "--recon",
        str(tmp_path / "fused" / "Barn.ply"),
        "--gt",
        str(gt_root / "Barn"),
        "--traj",
        str(tmp_path / "Barn.log"),
    )
    _evaluate(*args, "--out", str(tmp_path / "ransac"))
    _evaluate(*args, "--refine", "--out", str(tmp_path / "s"))
    capsys.readouterr()
    for out in ("ransac", "s"):
        assert float(list(csv.reader((tmp_path / out / "tnt_scores.csv").open()))[1][4]) == 100.0
    # the RANSAC transform maps the user's frame onto the GT: the sheet's points land on themselves, up to
    # the log's 8 decimals (~1e-8 relative on the camera centres, times the scale 4 and coordinates ~1). The
    # ICP may then slide the flat grid along itself by a grid step, which leaves the scores at 100 %.
    aligned = np.loadtxt(tmp_path / "ransac" / "Barn_refined_trans.txt")
    assert np.abs(apply_transform(aligned, apply_transform(own, colmap)) - _flat()).max() < 1e-6
    assert "(camera-log RANSAC, ICP-refined)" in (tmp_path / "s" / "tnt_scores.md").read_text()


def test_dense_cluster_of_coincident_points(tnt_gt, tmp_path, capsys):
    import csv

    gt_root, trans = tnt_gt
    # 300 000 copies of one point inside the crop beside the sheet: one τ/2 voxel, scored as one point
    cluster = np.vstack([_flat(), np.tile([[0.2, 0.2, 0.3]], (300_000, 1))])
    _write_recon(tmp_path / "fused" / "Barn.ply", cluster, trans)
    _evaluate(
        "tnt",
        "--recon",
        str(tmp_path / "fused"),
        "--gt",
        str(gt_root),
        "--refine",
        "--out",
        str(tmp_path / "s"),
    )
    capsys.readouterr()
    row = list(csv.reader((tmp_path / "s" / "tnt_scores.csv").open()))[1]
    assert int(row[5]) == int(row[6]) + 1 and float(row[3]) == 100.0
