"""gcmvs.test: test scenes in the MVSNet layout (DTU test, Tanks and Temples, custom) and the per-view outputs
fusion reads, on a synthetic DTU test scan and on a real COLMAP-converted capture.

Float comparisons (error model): depth hypotheses are float32 with one rounding per plane
(≤ ulp/2: 1.5e-5 at 427, 5.8e-6 relative to the 2.65 step ≤ rel 1e-5; ≤ 3e-5 relative to the
steps of the other layouts ≤ rel 1e-4); camera values scaled once in float64 (default rtol 1e-7)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from conftest import CONF
from gcmvs.data.io import Camera, read_cam, read_pfm
from gcmvs.data.testsets import MVSTestDataset, inference_hypotheses, mvs_input_size

REAL = Path(__file__).resolve().parents[2] / "shared" / "real" / "colmap_object_8views"


@pytest.mark.parametrize(
    ("size", "limit", "expected"),
    [
        ((1200, 1600), (864, 1152), (864, 1152)),  # DTU: scale 0.72
        ((1591, 2400), (864, 1152), (736, 1152)),  # too wide after the height scale: the width decides
        ((1080, 1920), None, (1056, 1920)),  # Tanks and Temples: native, floored to multiples of 32
        ((1080, 2048), None, (1056, 2048)),
        ((300, 400), (864, 1152), (288, 384)),  # small: only floored
    ],
)
def test_input_size_rule(size, limit, expected):
    assert mvs_input_size(*size, limit) == expected


def test_hypotheses_rules():
    cam = Camera(np.eye(4), np.eye(3), depth_min=425.0, depth_interval=2.5, depth_num=192, depth_max=905.0)
    dtu = inference_hypotheses(cam, 192, 1.06, "dtu")
    assert len(dtu) == 192 and dtu[0] == 425.0 and dtu[1] - dtu[0] == pytest.approx(2.65, rel=1e-5)
    tnt_cam = Camera(np.eye(4), np.eye(3), depth_min=4.336407, depth_max=8.482101)
    tnt = inference_hypotheses(tnt_cam, 192, 1.06, "auto")  # a 'min max' line: the tnt rule, no scale
    assert len(tnt) == 192
    assert tnt[-1] == pytest.approx(4.336407 + 191 * (8.482101 - 4.336407) / 192, rel=1e-6)
    no_max = Camera(np.eye(4), np.eye(3), depth_min=1.0, depth_interval=0.1)
    with pytest.raises(Exception, match="min max"):
        inference_hypotheses(no_max, 8, 1, "tnt")


@pytest.fixture(scope="module")
def scan(tmp_path_factory) -> Path:
    from gcmvs.data.synthetic import generate

    root = tmp_path_factory.mktemp("dtu_test")
    generate("dtu_test", root, scenes=1, views=4, height=128, width=160, seed=0, progress=False)
    return root


def run_test(overrides: list[str], out: Path):
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    from gcmvs.test import run

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(
            "test",
            overrides=[*overrides, f"out_dir={out}", "num_workers=0", "cascade.ndepths=[16,8,8]"],
            return_hydra_config=True,
        )
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir, cfg.hydra.runtime.cwd = str(out), str(out.parent)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return run(cfg)


def test_dtu_test_outputs_resume_and_overwrite(scan, random_weights, tmp_path):
    out = tmp_path / "out"
    args = [
        f"scenes.root={scan}",
        "scenes.scenes=[scan1]",
        f"ckpt_path={random_weights}",
        "scenes.max_size=[96,128]",
        "batch_size=2",
    ]
    run_test(args, out)
    folder = out / "scan1"
    file_cam = read_cam(scan / "scan1" / "cams" / "00000002_cam.txt")
    cam = read_cam(folder / "cams" / "00000002_cam.txt")
    scale = np.array([[128 / 400], [96 / 300]])  # 400x300 images -> 128x96 network input
    np.testing.assert_allclose(cam.intrinsic[:2], file_cam.intrinsic[:2] * scale)
    np.testing.assert_array_equal(cam.extrinsic, file_cam.extrinsic)
    assert (cam.depth_min, cam.depth_num) == (file_cam.depth_min, 192)
    for v in range(4):
        depth = read_pfm(folder / "depth_est" / f"{v:08d}.pfm")
        conf = read_pfm(folder / "confidence" / f"{v:08d}.pfm")
        assert depth.shape == conf.shape == (96, 128)
        assert np.isfinite(depth).all() and (depth > 0).all()
        assert (conf >= 0).all() and (conf <= 1 + 1e-5).all()
        assert (folder / "images" / f"{v:08d}.jpg").is_file()
        assert (folder / "depth_est" / f"{v:08d}.png").is_file()
    assert (folder / "pair.txt").read_text() == (scan / "scan1" / "pair.txt").read_text()

    stamp = (folder / "depth_est" / "00000001.pfm").stat().st_mtime_ns
    (folder / "cams" / "00000003_cam.txt").unlink()  # an interrupted view: redone, the others skipped
    run_test(args, out)
    assert (folder / "depth_est" / "00000001.pfm").stat().st_mtime_ns == stamp
    assert (folder / "cams" / "00000003_cam.txt").is_file()
    run_test([*args, "overwrite=true"], out)
    assert (folder / "depth_est" / "00000001.pfm").stat().st_mtime_ns != stamp


def test_missing_scene_names_the_folder(scan):
    from gcmvs.data.errors import DatasetLayoutError

    with pytest.raises(DatasetLayoutError, match="scan7"):
        MVSTestDataset(scan, ["scan7"])


@pytest.mark.skipif(not REAL.is_dir(), reason="needs the shared real files")
def test_real_colmap_capture_runs_through_inference(random_weights, tmp_path):
    root = tmp_path / "custom"
    shutil.copytree(REAL, root / "object")
    data = MVSTestDataset(
        root,
        None,
        num_views=3,
        max_size=(96, 160),
        cam_dir="cams",
        image_dirs=["images"],
        depth_line="auto",
        range_rule="auto",
    )
    assert data.scenes == ["object"] and len(data) == 8
    sample = data[0]
    assert sample["imgs"].shape == (3, 3, 96, 128) and sample["view_ids"].tolist()[0] == 0
    run_test(
        [
            "scenes=custom",
            f"scenes.root={root}",
            f"ckpt_path={random_weights}",
            "scenes.max_size=[96,160]",
            "scenes.num_views=3",
        ],
        tmp_path / "out",
    )
    lo, hi = 4.336407, 8.482101  # view 0's range (cams/00000000_cam.txt)
    depth = read_pfm(tmp_path / "out" / "object" / "depth_est" / "00000000.pfm")
    assert depth.shape == (96, 128) and np.isfinite(depth).all()
    assert lo * 0.5 < np.median(depth) < hi * 2
    assert sorted(int(p.stem) for p in (tmp_path / "out" / "object" / "depth_est").glob("*.pfm")) == [
        0,
        1,
        11,
        27,
        28,
        30,
        33,
        34,
    ]


def test_cli_names_what_is_missing(tmp_path):
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "gcmvs.test", f"hydra.run.dir={tmp_path / 'run'}"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1
    assert "gcmvs.test: error: ckpt_path, scenes.root: mandatory value not set" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_blendedmvs_scenes_through_inference_and_scoring(random_weights, tmp_path, synthetic_roots):
    import json
    import subprocess
    import sys

    root = synthetic_roots["blendedmvs"]
    data = MVSTestDataset(
        root,
        "validation_list.txt",
        num_views=3,
        num_depth=128,
        interval_scale=1.0,
        max_size=None,
        cam_dir="cams",
        image_dirs=["blended_images"],
        depth_line="min_max",
        range_rule="tnt",
        pair_file="cams/pair.txt",
    )
    scene = data.scenes[0]
    assert len(data) == 16 and data[0]["imgs"].shape == (3, 3, 128, 160)
    cam = data.cameras[scene][data.samples[0][1]]
    values = data[0]["depth_values"].numpy()
    assert values[0] == np.float32(cam.depth_min)
    assert values[1] - values[0] == pytest.approx((cam.depth_max - cam.depth_min) / 128, rel=1e-4)

    run_test(
        ["scenes=blendedmvs", f"scenes.root={root}", f"ckpt_path={random_weights}", "scenes.num_views=3"],
        tmp_path / "pred",
    )
    command = [
        sys.executable,
        "-m",
        "gcmvs.evaluate",
        "blendedmvs",
        "--pred",
        str(tmp_path / "pred"),
        "--root",
        str(root),
        "--out",
        str(tmp_path / "scores"),
    ]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    scores = json.loads((tmp_path / "scores" / "blendedmvs_scores.json").read_text())
    assert scores["n_images"] == 16 and scores["scenes"] == [scene]
    assert 0 <= scores["e3_pct_above_3_intervals"] <= scores["e1_pct_above_1_interval"] <= 100
    assert scores["epe_intervals"] > 0


def test_synthetic_preset_generates_the_same_scans_with_their_ground_truth(scan, random_weights, tmp_path):
    out = tmp_path / "out"
    run_test(
        [
            "scenes=synthetic",
            f"paths.cache_dir={tmp_path / 'cache'}",
            "scenes.num_scenes=1",
            "scenes.views=4",
            f"ckpt_path={random_weights}",
            "scenes.max_size=[96,128]",
        ],
        out,
    )
    generated = next((tmp_path / "cache").glob("dtu_test_*"))
    assert (generated / "Points" / "stl" / "stl001_total.ply").is_file()  # scorable with evaluate dtu
    for v in range(4):  # the settings of the `scan` fixture: the same rig
        ours, fixture = (
            read_cam(root / "cams" / f"{v:08d}_cam.txt") for root in (generated / "scan1", scan / "scan1")
        )
        np.testing.assert_array_equal(ours.extrinsic, fixture.extrinsic)
        assert read_pfm(out / "scan1" / "depth_est" / f"{v:08d}.pfm").shape == (96, 128)


def test_reused_pyramids_give_the_network_own_outputs(scan, random_weights, tmp_path):
    """The 4-view scan: each view serves as the reference and as a source of the 3 others, so with the cache
    each image's pyramid is computed once and reused 16 - 4 times; every written depth and confidence is
    bit-equal to the network's own forward on that sample (an eval-mode pyramid does not depend on the batch
    it comes in, so reuse changes no operation)."""
    import torch

    from gcmvs.inference import PyramidCache, confidence_product, infer_views, inference_model, reuse_order
    from gcmvs.models.checkpoint import load_model

    model = inference_model(load_model(random_weights), ndepths=[16, 8, 8]).eval()
    dataset = MVSTestDataset(scan, ["scan1"], num_views=4, max_size=(96, 128))
    seen = {}
    original = PyramidCache.__call__

    def spy(self, imgs, keys):
        seen["cache"] = self
        return original(self, imgs, keys)

    PyramidCache.__call__ = spy
    try:
        assert infer_views(model, dataset, tmp_path, torch.device("cpu"), batch_size=2, progress=False) == 4
    finally:
        PyramidCache.__call__ = original
    assert (seen["cache"].computed, seen["cache"].reused) == (4, 12)
    order = reuse_order(dataset.samples, range(4))
    for pair in (order[:2], order[2:]):  # the batches infer_views ran
        samples = [dataset[i] for i in pair]
        batch = {
            k: torch.stack([s[k] for s in samples])
            for k in ("imgs", "intrinsics", "extrinsics", "depth_values")
        }
        with torch.no_grad():
            outputs = model(batch)
        for b, index in enumerate(pair):
            ref = dataset.samples[index][1]
            written = read_pfm(tmp_path / "scan1" / "depth_est" / f"{ref:08d}.pfm")
            np.testing.assert_array_equal(written, outputs["stage3"]["depth"][b].numpy())
            confidence = read_pfm(tmp_path / "scan1" / "confidence" / f"{ref:08d}.pfm")
            np.testing.assert_array_equal(confidence, confidence_product(outputs)[b].numpy())


def test_pyramid_cache_keeps_what_is_asked_for_soonest_within_its_budget():
    """Belady's rule on a known plan: a pyramid not asked for again is not kept; when the budget is full the
    one asked for last goes; the budget is never exceeded; a request off the plan is an error."""
    import torch

    from gcmvs.inference import PyramidCache

    class Counting:
        calls: list[float] = []

        def pyramids(self, imgs):
            Counting.calls.append(imgs[0, 0, 0, 0, 0].item())
            return [{"stage1": imgs[:, 0].mean(1, keepdim=True).clone()}]  # [1, 1, 8, 8]: 256 bytes

    one = 8 * 8 * 4
    imgs = {k: torch.full((1, 1, 3, 8, 8), float(i)) for i, k in enumerate("abcd")}
    plan = list("abcadbca")
    cache = PyramidCache(Counting(), plan, max_bytes=2 * one)
    got = []
    for key in plan:
        got.append(cache(imgs[key], [[key]])[0]["stage1"])
        assert cache.bytes <= 2 * one
    # a, b kept; c (next used at 6, after a at 3 and b at 5) is computed but not kept; d is never asked for
    # again; at the last a only a is left
    assert Counting.calls == [0, 1, 2, 3, 2]
    assert (cache.computed, cache.reused, cache.bytes) == (5, 3, 0)
    for key, value in zip(plan, got, strict=True):
        torch.testing.assert_close(value, imgs[key][:, 0].mean(1, keepdim=True), rtol=0, atol=0)
    with pytest.raises(ValueError, match="keys"):
        cache(torch.rand(1, 2, 3, 8, 8), [["a"]])
    with pytest.raises(RuntimeError, match="plan"):
        PyramidCache(Counting(), ["a"], one)(imgs["b"], [["b"]])


def test_reuse_order_puts_windows_that_share_images_together():
    """Two interleaved groups of views (even ids see even sources, odd ids odd ones): the order visits one
    group, then the other; scenes stay in their order and the first window of each comes first."""
    from gcmvs.inference import reuse_order

    samples = [("s", v, [(v + 2) % 8, (v + 4) % 8]) for v in range(8)] + [("t", 0, [1]), ("t", 1, [0])]
    order = reuse_order(samples, range(10))
    assert sorted(order) == list(range(10))
    assert [samples[i][1] % 2 for i in order[:8]] == [0, 0, 0, 0, 1, 1, 1, 1]
    assert order[0] == 0 and order[8:] == [8, 9]
    assert reuse_order(samples, [3, 9]) == [3, 9]
