"""gcmvs.lit.pointcloud: DTU point-cloud metrics as a training callback, on tiny synthetic scans — the logged
values are the DTU scorer's on the clouds it wrote, it fires only every K epochs, bad paths stop the run when
fitting starts, and the in-process inference loop writes what ``python -m gcmvs.test`` writes.

Float comparisons (error model): logged values are the scorer's float64 numbers passed through
float32 logging (≤ eps/2 ≈ 6e-8 relative ≤ rel 1e-6); cameras are written as exact float64 text, the
test and training files holding one camera computed along two float64 paths (≲ 1e-12 apart, atol 1e-6)."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import CONF, run_inprocess
from gcmvs.config import ConfigError
from gcmvs.data.cache import ensure_synthetic
from gcmvs.data.io import read_cam, read_image
from gcmvs.evaluation import evaluate_dtu, load_dtu_gt
from gcmvs.evaluation.dtu import read_points
from gcmvs.lit.pointcloud import PointCloudMetrics

# 2 scans x 4 views, 128 x 160 training images (the smallest the DTU layout and the 3-D U-Nets allow), N = 2,
# M = 2, 8 planes per stage, plain features: a light network
DATA = {"scenes": 2, "views": 4, "height": 128, "width": 160}
TINY = [
    "+experiment=smoke",
    *(f"data.{k}={v}" for k, v in DATA.items()),
    "data.num_views_net=2",
    "gc.num_gc_views=2",
    "model.ndepths=[8,8,8]",
    "model.feature=plain",
    "trainer.limit_train_batches=1",
    "data.val_views=net",
    "trainer.limit_val_batches=1",
    "callbacks.steps=null",
    "callbacks.best=null",
    "callbacks.lr_monitor=null",
    "callbacks.figures=null",
    "callbacks.progress=null",
]
# small test-time settings (400x300 test images -> 64x64); fusion keeps every pixel, so that a barely trained
# network still leaves points
POINTCLOUD = [
    "+callbacks/pointcloud=synthetic",
    "callbacks.pointcloud.num_views=2",
    "callbacks.pointcloud.max_size=[64,96]",
    "callbacks.pointcloud.ndepths=[8,8,8]",
    "callbacks.pointcloud.fusion={conf:0.0,thres_view:0}",
]
SCORES = ("acc", "comp", "overall")


def _test_layout(cache: Path) -> Path:
    """The DTU-test-layout copy of the tiny scans (what the callback generates from the data config)."""
    return ensure_synthetic(cache, "dtu_test", seed=0, **DATA)


@pytest.fixture(scope="module")
def fitted(tmp_path_factory, synthetic_cache) -> Path:
    """Two epochs with the callback every 2 epochs over scans 1 and 2 (it fires after epoch 1 only)."""
    run = tmp_path_factory.mktemp("pointcloud") / "run"
    run_inprocess(
        [
            *TINY,
            *POINTCLOUD,
            "trainer.max_epochs=2",
            "callbacks.pointcloud.every_n_epochs=2",
            "callbacks.pointcloud.scans=[1,2]",
        ],
        run,
        synthetic_cache,
    )
    return run


def test_logged_values_are_the_scores_of_the_written_clouds(fitted, synthetic_cache):
    final = json.loads((fitted / "metrics.json").read_text())["final"]
    gt_root = _test_layout(synthetic_cache)
    rows = {}
    for scan in (1, 2):  # rescored from the PLY files, as `python -m gcmvs.evaluate dtu` would
        points = read_points(fitted / "pointcloud" / f"mvsnet{scan:03d}_l3.ply")
        rows[scan] = evaluate_dtu(points, load_dtu_gt(gt_root, scan))
        assert all(math.isfinite(rows[scan][k]) for k in SCORES)
        logged = final[f"val/pointcloud/scan{scan}/overall_mm"]  # float32, as Lightning logs
        assert logged == pytest.approx(rows[scan]["overall"], rel=1e-6)
    acc = (rows[1]["acc"] + rows[2]["acc"]) / 2  # MATLAB summary: mean acc, mean comp, their average
    comp = (rows[1]["comp"] + rows[2]["comp"]) / 2
    expected = {"acc": acc, "comp": comp, "overall": (acc + comp) / 2}
    for key in SCORES:
        assert final[f"val/pointcloud/{key}_mm"] == pytest.approx(expected[key], rel=1e-6)
    record = json.loads((fitted / "pointcloud" / "scores.json").read_text())
    assert (record["epoch"], [r["scan"] for r in record["scans"]]) == (1, [1, 2])
    assert [r["overall"] for r in record["scans"]] == [rows[1]["overall"], rows[2]["overall"]]  # float64
    assert not list((fitted / "pointcloud").glob(".depth-*"))  # the depth maps were temporary


def test_fires_only_every_k_epochs(fitted):
    with open(fitted / "csv" / "metrics.csv", newline="") as f:
        validations = [r for r in csv.DictReader(f) if r["val/abs_err_mm"]]
    assert [int(r["epoch"]) for r in validations] == [0, 1]
    assert [bool(r["val/pointcloud/overall_mm"]) for r in validations] == [False, True]


def test_synthetic_test_layout_holds_the_training_scans(fitted, synthetic_cache):
    from gcmvs.data.cache import synthetic_name
    from gcmvs.data.synthetic import dtu_crop

    train = synthetic_cache / synthetic_name("dtu", seed=0, **DATA)
    test = _test_layout(synthetic_cache)
    for v in range(DATA["views"]):
        np.testing.assert_allclose(
            read_cam(test / "scan2" / "cams" / f"{v:08d}_cam.txt").extrinsic,
            read_cam(train / "Cameras" / "train" / f"{v:08d}_cam.txt").extrinsic,
            atol=1e-6,
        )
    # the 1600s x 1200s test image of light 3, strided and centre-cropped, is the training image of light 3
    rows, cols = dtu_crop(DATA["height"], DATA["width"]).raw_slices
    test_image = read_image(test / "scan2" / "images" / "00000000.jpg")[rows, cols]
    same = read_image(train / "Rectified" / "scan2_train" / "rect_001_3_r5000.png").astype(float)
    other = read_image(train / "Rectified" / "scan1_train" / "rect_001_3_r5000.png").astype(float)
    assert np.abs(test_image - same).mean() < 6  # JPEG
    assert np.abs(test_image - other).mean() > 4 * np.abs(test_image - same).mean()


def test_missing_ground_truth_fails_at_fit_start(synthetic_cache, tmp_path):
    root = _test_layout(synthetic_cache)
    gt = tmp_path / "gt"
    shutil.copytree(root / "Points", gt / "Points")
    shutil.copytree(root / "ObsMask", gt / "ObsMask")
    (gt / "ObsMask" / "Plane2.mat").unlink()
    run = tmp_path / "run"
    with pytest.raises(FileNotFoundError, match=r"ObsMask/Plane2\.mat"):
        run_inprocess(
            [
                *TINY,
                *POINTCLOUD,
                f"callbacks.pointcloud.scenes_root={root}",
                f"callbacks.pointcloud.gt_root={gt}",
            ],
            run,
            synthetic_cache,
        )
    record = json.loads((run / "metrics.json").read_text())
    assert (record["status"], record["step"]) == ("failed", 0)  # before the first training step
    assert not (run / "checkpoints").exists()


def test_real_data_needs_both_roots(tmp_path):
    trainer = SimpleNamespace(datamodule=SimpleNamespace(val_scans=["scan3"]), is_global_zero=True)
    with pytest.raises(ConfigError, match=r"callbacks\.pointcloud\.scenes_root and .*gt_root are required"):
        PointCloudMetrics(tmp_path).setup(trainer, None, "fit")
    with pytest.raises(ConfigError, match="callbacks.pointcloud.gt_root is required"):
        PointCloudMetrics(tmp_path, scenes_root=tmp_path).setup(trainer, None, "fit")
    with pytest.raises(ConfigError, match="thres_views"):
        PointCloudMetrics(tmp_path, fusion={"thres_views": 3})


def test_infer_views_writes_what_the_command_writes(fitted, synthetic_cache, tmp_path):
    import torch
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    from gcmvs.data.testsets import MVSTestDataset
    from gcmvs.inference import infer_views, inference_model
    from gcmvs.models.checkpoint import load_model
    from gcmvs.test import run

    root, ckpt = _test_layout(synthetic_cache), fitted / "checkpoints" / "last.ckpt"
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(
            "test",
            overrides=[
                f"scenes.root={root}",
                "scenes.scenes=[scan1]",
                "scenes.num_views=2",
                "scenes.max_size=[64,96]",
                f"ckpt_path={ckpt}",
                f"out_dir={tmp_path / 'cli'}",
                "num_workers=0",
                "device=cpu",
                "cascade.ndepths=[8,8,8]",
            ],
            return_hydra_config=True,
        )
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir, cfg.hydra.runtime.cwd = str(tmp_path), str(tmp_path)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    run(cfg)
    dataset = MVSTestDataset(root, ["scan1"], num_views=2, max_size=(64, 96), depth_line="min_interval")
    model = inference_model(load_model(ckpt), [8, 8, 8], [1.6, 0.7, 0.3]).eval()
    views = DATA["views"]
    assert infer_views(model, dataset, tmp_path / "lib", torch.device("cpu"), progress=False) == views
    files = sorted(p.relative_to(tmp_path / "cli") for p in (tmp_path / "cli").rglob("*") if p.is_file())
    assert len(files) == 1 + 6 * views  # pair.txt; per view depth and confidence (pfm + png), cam, image
    assert files == sorted(
        p.relative_to(tmp_path / "lib") for p in (tmp_path / "lib").rglob("*") if p.is_file()
    )
    for name in files:
        assert (tmp_path / "cli" / name).read_bytes() == (tmp_path / "lib" / name).read_bytes(), name


def test_dtu_preset_is_the_reference_test_setting():
    from hydra import compose, initialize_config_dir

    from gcmvs.config import check_config
    from gcmvs.train import ROOT_KEYS

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        train = compose("train", overrides=["+experiment=dtu_m8", "+callbacks/pointcloud=dtu"])
        test = compose("test", overrides=["scenes=dtu_test"])
    check_config(train, ROOT_KEYS)
    cb = train.callbacks.pointcloud
    assert (cb.scenes_root, cb.gt_root, cb.scans, cb.method) == (None, None, None, "normal")
    for key in ("num_views", "num_depth", "interval_scale", "max_size"):
        assert cb[key] == test.scenes[key], key
    assert cb.ndepths == test.cascade.ndepths
    assert cb.depth_interval_ratios == test.cascade.depth_interval_ratios
