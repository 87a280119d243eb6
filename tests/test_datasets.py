"""gcmvs.data.datasets on tiny DTU / BlendedMVS trees written with gcmvs.data.io: exact crops, K, masks, view
counts (N network images, V = 1 + max(N - 1, M) cameras, M GC ground truths) and errors naming the file.

Float comparisons (error model): each one states its own (float32 values of float64 file numbers)."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, Subset

from gcmvs.data import (
    STAGES,
    BlendedMVSDataset,
    Camera,
    DTUTrainDataset,
    MVSFormatError,
    stage_pyramid,
    write_cam,
    write_image,
    write_pair,
    write_pfm,
)
from gcmvs.data.datasets import crop_window

STRIDE = {"stage1": 4, "stage2": 2, "stage3": 1}


def _extrinsic(view: int) -> np.ndarray:
    angle = 0.1 * view
    e = np.eye(4)
    e[:3, :3] = [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
    e[:3, 3] = [-50.0 * view, 3.0, 7.5]
    return e


def _ring_pairs(num_views: int) -> dict[int, list[tuple[int, float]]]:
    return {r: [((r + k) % num_views, 100.0 - k) for k in range(1, num_views)] for r in range(num_views)}


def _raw_depth(view: int, raw_h: int, raw_w: int) -> np.ndarray:
    """Every raw pixel has its own value (exact in float32), so any crop / stride error shows."""
    y, x = np.mgrid[0:raw_h, 0:raw_w]
    return (1 + 1000 * y + x + 500_000 * view).astype(np.float32)


def _visual(view: int, raw_h: int, raw_w: int) -> np.ndarray:
    y, x = np.mgrid[0:raw_h, 0:raw_w]
    return ((x + 3 * y + view) % 23).astype(np.uint8)  # 0..22: both sides of the > 10 threshold, 10 included


def make_dtu(root: Path, *, num_views: int = 5, width: int = 160, lights=(0, 1), scans=(1,), pairs=None):
    """A DTU training tree at s = width / 640 (raw ground truth 1600s x 1200s, K at 1/4 of the images)."""
    height, raw_w, raw_h = width * 4 // 5, width * 5 // 2, width * 15 // 8
    write_pair(root / "Cameras" / "pair.txt", pairs or _ring_pairs(num_views))
    for v in range(num_views):
        k = np.array([[50.0 + v, 0.1, width / 8 + 0.25], [0, 52.0, height / 8 + 0.5], [0, 0, 1]])
        write_cam(
            root / "Cameras" / "train" / f"{v:08d}_cam.txt",
            Camera(_extrinsic(v), k, depth_min=425.0, depth_interval=2.5),
        )
    y, x = np.mgrid[0:height, 0:width]
    for scan in scans:
        images, gt = root / "Rectified" / f"scan{scan}_train", root / "Depths_raw" / f"scan{scan}"
        for v in range(num_views):
            for light in lights:
                rgb = np.stack([np.full_like(x, 20 * v + light), x % 256, y % 256], axis=-1).astype(np.uint8)
                write_image(images / f"rect_{v + 1:03d}_{light}_r5000.png", rgb)
            write_pfm(gt / f"depth_map_{v:04d}.pfm", _raw_depth(v, raw_h, raw_w))
            write_image(gt / f"depth_visual_{v:04d}.png", _visual(v, raw_h, raw_w))
    return height, width, raw_h, raw_w


def _expected_crop(raw: np.ndarray, height: int, width: int) -> np.ndarray:
    """Naive index arithmetic: half-resize keeps raw pixel 2i, then the centre crop starts at (top, left)."""
    top, left = (raw.shape[0] // 2 - height) // 2, (raw.shape[1] // 2 - width) // 2
    rows, cols = 2 * (np.arange(height) + top), 2 * (np.arange(width) + left)
    return raw[np.ix_(rows, cols)]


def test_stage_pyramid_equals_cv2_nearest_resize():
    full = np.random.default_rng(0).normal(size=(128, 160)).astype(np.float32)
    pyramid = stage_pyramid(full)
    for stage, k in STRIDE.items():
        expected = cv2.resize(full, (160 // k, 128 // k), interpolation=cv2.INTER_NEAREST)
        np.testing.assert_array_equal(pyramid[stage], expected)
        assert pyramid[stage].flags.c_contiguous
    stacked = stage_pyramid(np.stack([full, 2 * full]))
    np.testing.assert_array_equal(stacked["stage1"][1], 2 * pyramid["stage1"])


def test_dtu_sample_matches_naive_pipeline(tmp_path):
    height, width, raw_h, raw_w = make_dtu(tmp_path)
    ds = DTUTrainDataset(tmp_path, [1], num_views_net=3, num_gc_views=2, lights=[0, 1])
    assert len(ds) == 5 * 2
    sample = ds[3]  # ref view 1, light 1
    assert (sample["scan"], sample["ref_view"], sample["light"]) == ("scan1", 1, 1)
    assert sample["view_ids"].tolist() == [1, 2, 3]

    imgs = sample["imgs"]
    assert imgs.shape == (3, 3, height, width) and imgs.dtype == torch.float32
    for i, v in enumerate([1, 2, 3]):
        assert torch.all(imgs[i, 0] == (20 * v + 1) / 255.0)
    x = torch.arange(width, dtype=torch.float32)
    assert torch.equal(imgs[0, 1, 5], x / 255.0)  # RGB order and row/column orientation
    assert torch.equal(imgs[0, 2, :, 7], torch.arange(height, dtype=torch.float32) / 255.0)

    k = sample["intrinsics"]
    assert k.shape == (3, 3, 3) and k.dtype == torch.float32
    np.testing.assert_allclose(
        k[0].numpy(), [[4 * 51.0, 0.4, width / 2 + 1], [0, 208, height / 2 + 2], [0, 0, 1]]
    )
    # Error model: the file's float64 values as float32: eps/2 relative (≈ 6e-8) of entries ≤ ~100: ≤ 6e-6.
    np.testing.assert_allclose(sample["extrinsics"][2].numpy(), _extrinsic(3), atol=1e-5)

    for stage, s in STRIDE.items():
        depth = _expected_crop(_raw_depth(1, raw_h, raw_w), height, width)[::s, ::s]
        mask = _expected_crop(_visual(1, raw_h, raw_w), height, width)[::s, ::s] > 10
        assert torch.equal(sample["depth"][stage], torch.from_numpy(depth))
        assert sample["mask"][stage].dtype == torch.bool
        assert torch.equal(sample["mask"][stage], torch.from_numpy(mask))
        src = sample["src_depths"][stage]
        assert src.shape == (2, height // s, width // s)
        for j, v in enumerate([2, 3]):
            expected = _expected_crop(_raw_depth(v, raw_h, raw_w), height, width)[::s, ::s]
            assert torch.equal(src[j], torch.from_numpy(expected))
    # s = 1/4: raw 400x300 halves to 200x150, offsets (11, 20); stage-1 pixel (1, 2) is crop pixel (4, 8).
    assert sample["depth"]["stage1"][1, 2] == 1 + 1000 * 2 * (4 + 11) + 2 * (8 + 20) + 500_000

    values = sample["depth_values"]
    assert values.shape == (192,) and values.dtype == torch.float32
    assert values[0] == 425.0 and abs(values[-1].item() - 931.1488) < 1e-4  # reference float32 arange
    # Error model: float32 planes 425 + k·2.649994 ≤ 931 (ulp 6.1e-5), each rounded once (≤ ulp/2): a
    # difference of two is within one ulp, 6.1e-5 ≤ 1e-4, of the step.
    np.testing.assert_allclose(np.diff(values.numpy()), 2.649994, atol=1e-4)
    assert abs(sample["depth_interval"].item() - 2.65) < 1e-6


def test_crop_window_covers_exactly_the_admissible_corners():
    """Naive enumeration: with one valid pixel, the corners drawn are all and only the stage-1-aligned
    corners of windows inside the frame that hold it."""
    mask = np.zeros((128, 160), bool)
    for py, px in [(70, 9), (0, 159), (127, 0), (64, 96)]:
        mask[:] = False
        mask[py, px] = True
        expected = {
            (y0, x0)
            for y0 in range(0, 128 - 64 + 1, 4)
            for x0 in range(0, 160 - 96 + 1, 4)
            if y0 <= py < y0 + 64 and x0 <= px < x0 + 96
        }
        torch.manual_seed(0)
        drawn = {crop_window(mask, (64, 96)) for _ in range(3000)}
        assert drawn == expected, (py, px)


def test_dtu_crop_is_one_window_of_every_view(tmp_path):
    height, width, _, _ = make_dtu(tmp_path)
    whole = DTUTrainDataset(tmp_path, [1], num_views_net=3, num_gc_views=2, lights=[0])
    cropped = DTUTrainDataset(tmp_path, [1], num_views_net=3, num_gc_views=2, lights=[0], crop=(64, 96))
    full = whole[2]
    torch.manual_seed(3)
    corners = set()
    for _ in range(12):
        sample = cropped[2]
        shift = full["intrinsics"][:, :2, 2] - sample["intrinsics"][:, :2, 2]
        x0, y0 = int(shift[0, 0]), int(shift[0, 1])
        corners.add((y0, x0))
        # exact: K's entries are small multiples of 1/4 plus integer shifts, all exact in float32
        assert torch.equal(shift, torch.tensor([[x0, y0]] * 3, dtype=torch.float32))
        assert x0 % 4 == 0 and y0 % 4 == 0 and 0 <= y0 <= height - 64 and 0 <= x0 <= width - 96
        assert torch.equal(sample["imgs"], full["imgs"][..., y0 : y0 + 64, x0 : x0 + 96])
        for key in ("extrinsics", "depth_values", "depth_interval", "view_ids"):
            assert torch.equal(sample[key], full[key])
        for stage, k in STRIDE.items():
            rows, cols = slice(y0 // k, (y0 + 64) // k), slice(x0 // k, (x0 + 96) // k)
            for key in ("depth", "mask", "src_depths"):
                assert torch.equal(sample[key][stage], full[key][stage][..., rows, cols]), (key, stage)
        assert sample["mask"]["stage3"].any()
    assert len(corners) > 3  # the window moves

    with pytest.raises(ValueError, match="multiples of 32"):
        DTUTrainDataset(tmp_path, [1], num_views_net=3, num_gc_views=2, crop=(64, 90))
    too_big = DTUTrainDataset(tmp_path, [1], num_views_net=3, num_gc_views=2, lights=[0], crop=(160, 96))
    with pytest.raises(
        ValueError, match=r"rect_001_0_r5000.png: crop 96x160 is larger than the 160x128 image"
    ):
        too_big[0]


def test_dtu_real_resolution_crop_offsets(tmp_path):
    height, width, raw_h, raw_w = make_dtu(tmp_path, num_views=2, width=640, lights=(3,))
    assert (height, raw_h, raw_w) == (512, 1200, 1600)
    sample = DTUTrainDataset(tmp_path, ["scan1"], num_views_net=2, num_gc_views=1, lights=[3])[0]
    depth = sample["depth"]["stage3"]
    assert depth.shape == (512, 640)
    assert depth[0, 0] == 1 + 1000 * 88 + 160  # offsets 44 / 80 in the 800x600 half-resolution map
    assert depth[511, 639] == 1 + 1000 * 2 * (511 + 44) + 2 * (639 + 80)
    assert sample["intrinsics"][0, 0, 2] == pytest.approx(4 * (640 / 8 + 0.25))


@pytest.mark.parametrize(("net", "gc", "views"), [(2, 3, 4), (4, 1, 4), (3, 0, 3), (1, 2, 3)])
def test_dtu_view_counts(tmp_path, net, gc, views):
    height, width, _, _ = make_dtu(tmp_path, lights=(0,))
    sample = DTUTrainDataset(tmp_path, [1], num_views_net=net, num_gc_views=gc, lights=[0])[0]
    assert sample["imgs"].shape == (net, 3, height, width)  # only the network's images
    assert sample["view_ids"].tolist() == list(range(views))
    assert sample["intrinsics"].shape == (views, 3, 3) and sample["extrinsics"].shape == (views, 4, 4)
    assert sample["src_depths"]["stage2"].shape == (gc, height // 2, width // 2)
    for i in range(net):
        assert torch.all(sample["imgs"][i, 0] == 20 * i / 255.0)


def test_dtu_reads_only_the_network_images(tmp_path):
    make_dtu(tmp_path, lights=(0,))
    ds = DTUTrainDataset(tmp_path, [1], num_views_net=2, num_gc_views=3, lights=[0])
    full = ds[0]  # views 0 (ref), 1 (network source), 2 and 3 (GC only)
    images = tmp_path / "Rectified" / "scan1_train"
    for v in (2, 3):  # a broken GC-only image is never decoded: the sample is unchanged
        (images / f"rect_{v + 1:03d}_0_r5000.png").write_bytes(b"not a png")
    sample = ds[0]
    assert sample["imgs"].shape[0] == 2 and sample["intrinsics"].shape[0] == 4
    for key in ("imgs", "intrinsics", "extrinsics", "depth_values", "view_ids"):
        assert torch.equal(sample[key], full[key])
    for key in ("depth", "mask", "src_depths"):
        assert all(torch.equal(sample[key][s], full[key][s]) for s in STAGES)
    (images / "rect_002_0_r5000.png").write_bytes(b"not a png")  # view 1 is a network view
    with pytest.raises(MVSFormatError, match=r"rect_002_0_r5000\.png: cannot be decoded"):
        ds[0]


def test_dtu_skips_references_with_too_few_sources_and_collates(tmp_path):
    pairs = _ring_pairs(5)
    pairs[2] = pairs[2][:1]
    make_dtu(tmp_path, lights=(0, 4), scans=(1, 7), pairs=pairs)
    ds = DTUTrainDataset(tmp_path, [1, "scan7"], num_views_net=3, num_gc_views=2, lights=[0, 4])
    assert len(ds) == 2 * 4 * 2 and all(ref != 2 for _, ref, _, _ in ds.samples)
    batch = next(iter(DataLoader(ds, batch_size=2)))
    assert batch["imgs"].shape == (2, 3, 3, 128, 160)
    assert set(batch["depth"]) == set(STAGES) and batch["mask"]["stage1"].shape == (2, 32, 40)
    assert batch["src_depths"]["stage3"].shape == (2, 2, 128, 160)
    assert batch["scan"] == ["scan1", "scan1"] and batch["light"].tolist() == [0, 4]
    with pytest.raises(ValueError, match="no reference view has the 5 source views"):
        DTUTrainDataset(tmp_path, [1], num_views_net=3, num_gc_views=5, lights=[0, 4])


def test_dtu_errors_name_the_file(tmp_path):
    make_dtu(tmp_path, lights=(0,))
    scan = tmp_path / "Depths_raw" / "scan1"

    write_image(scan / "depth_visual_0000.png", np.full((300, 400), 10, np.uint8))  # 10 is not > 10
    with pytest.raises(MVSFormatError, match=r"depth_visual_0000\.png: reference mask is empty"):
        DTUTrainDataset(tmp_path, [1], num_views_net=2, num_gc_views=1, lights=[0])[0]
    write_image(scan / "depth_visual_0000.png", _visual(0, 300, 400))

    depth = _raw_depth(1, 300, 400)
    depth[200, 300] = np.nan
    write_pfm(scan / "depth_map_0001.pfm", depth)
    ds = DTUTrainDataset(tmp_path, [1], num_views_net=2, num_gc_views=1, lights=[0])
    with pytest.raises(MVSFormatError, match=r"depth_map_0001\.pfm: 1 non-finite value"):
        ds[1]  # the reference
    with pytest.raises(MVSFormatError, match=r"depth_map_0001\.pfm: 1 non-finite value"):
        ds[0]  # a GC source view

    write_pfm(scan / "depth_map_0002.pfm", np.ones((200, 300), np.float32))
    write_image(scan / "depth_visual_0002.png", np.full((200, 300), 255, np.uint8))
    with pytest.raises(MVSFormatError, match=r"depth_map_0002\.pfm: 300x200 map is too small"):
        ds[2]

    write_image(scan / "depth_visual_0003.png", np.full((300, 399), 255, np.uint8))
    with pytest.raises(MVSFormatError, match=r"depth_visual_0003\.png: mask is 399x300, the depth map"):
        ds[3]

    images = tmp_path / "Rectified" / "scan1_train"
    write_image(images / "rect_001_0_r5000.png", np.zeros((64, 80, 3), np.uint8))
    with pytest.raises(MVSFormatError, match=r"rect_001_0_r5000\.png: image is 80x64, the reference view"):
        ds[4]  # view 0 as the source of view 4

    (images / "rect_004_0_r5000.png").unlink()
    with pytest.raises(
        MVSFormatError,
        match=r"pair\.txt: 1 listed view id\(s\) have no image file in "
        r".*scan1_train.*: 3 \(view 3",
    ):
        DTUTrainDataset(tmp_path, [1], lights=[0], num_gc_views=2)
    with pytest.raises(FileNotFoundError, match="scan9_train"):
        DTUTrainDataset(tmp_path, [9], lights=[0], num_gc_views=2)


BLENDED_RANGE = {"depth_min": 6.0, "depth_interval": 0.05, "depth_num": 128, "depth_max": 12.4}


def make_blended(root: Path, scene: str, num_views: int = 6, size=(48, 64), depth_range=None):
    h, w = size
    depth_range = depth_range or BLENDED_RANGE
    pairs = _ring_pairs(num_views)
    pairs[num_views - 1] = pairs[num_views - 1][:2]
    write_pair(root / scene / "cams" / "pair.txt", pairs)
    y, x = np.mgrid[0:h, 0:w]
    for v in range(num_views):
        k = np.array([[60.0 + v, 0, w / 2], [0, 61.0, h / 2], [0, 0, 1]])
        write_cam(root / scene / "cams" / f"{v:08d}_cam.txt", Camera(_extrinsic(v), k, **depth_range))
        rgb = np.stack([np.full_like(x, 30 * v), x * 3, y * 4], axis=-1).astype(np.uint8)
        write_image(root / scene / "blended_images" / f"{v:08d}.jpg", rgb)
        write_pfm(root / scene / "rendered_depth_maps" / f"{v:08d}.pfm", _blended_depth(v, h, w))


def _blended_depth(view: int, h: int, w: int) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    depth = (5.0137 + 0.1 * x + 0.05 * y + 0.01 * view).astype(np.float32)
    depth[:3] = 0.0  # no data
    return depth


def test_blended_sample_matches_naive(tmp_path):
    make_blended(tmp_path, "sceneA")
    make_blended(tmp_path, "sceneB", num_views=4)
    (tmp_path / "list.txt").write_text("sceneA\nsceneB\n")
    ds = BlendedMVSDataset(tmp_path, tmp_path / "list.txt", num_views_net=4, num_gc_views=3, num_depth=128)
    # the last view of each scene lists 2 sources only: skipped
    assert len(ds) == 5 + 3
    assert len(BlendedMVSDataset(tmp_path, ["sceneB"], num_views_net=4, num_gc_views=3)) == 3
    sample = ds[2]
    assert (sample["scan"], sample["ref_view"], sample["light"]) == ("sceneA", 2, -1)
    assert sample["view_ids"].tolist() == [2, 3, 4, 5]
    assert sample["imgs"].shape == (4, 3, 48, 64)
    assert (sample["imgs"][:, 0, 20, 20] * 255 - torch.tensor([60.0, 90, 120, 150])).abs().max() < 4  # jpg
    np.testing.assert_allclose(sample["intrinsics"][1].numpy(), [[63, 0, 32], [0, 61, 24], [0, 0, 1]])

    interval = (12.4 - 6.0) / 128
    depth = _blended_depth(2, 48, 64).astype(np.float64)
    upper = 6.0 + interval * 127
    assert np.abs(depth - 6.0).min() > 1e-4 and np.abs(depth - upper).min() > 1e-4  # no ties in float32
    mask = (depth >= 6.0) & (depth <= upper)
    assert 0 < mask.mean() < 0.9
    for stage, s in STRIDE.items():
        assert torch.equal(sample["mask"][stage], torch.from_numpy(mask[::s, ::s]))
        assert torch.equal(sample["depth"][stage], torch.from_numpy(_blended_depth(2, 48, 64)[::s, ::s]))
        src = sample["src_depths"][stage]
        assert src.shape == (3, 48 // s, 64 // s)
        assert torch.equal(src[2], torch.from_numpy(_blended_depth(5, 48, 64)[::s, ::s]))
    values = sample["depth_values"]
    assert values.shape == (128,) and values[0] == 6.0 and abs(values[-1].item() - upper) < 1e-4
    assert sample["depth_interval"].item() == pytest.approx(interval)
    assert sample["eval_interval"].item() == pytest.approx(interval)


def test_blended_min_max_line_and_errors(tmp_path):
    make_blended(tmp_path, "s", depth_range={"depth_min": 6.0, "depth_max": 12.4})  # a 'min max' line
    ds = BlendedMVSDataset(tmp_path, ["s"], num_views_net=3, num_gc_views=2, num_depth=64)
    assert ds[0]["depth_values"][0] == 6.0 and ds[0]["depth_interval"].item() == pytest.approx(6.4 / 64)
    # the metrics' unit stays the evaluation's interval (Darmon et al.: / 128) whatever the planes
    assert ds[0]["eval_interval"].item() == pytest.approx(6.4 / 128)

    write_pfm(tmp_path / "s" / "rendered_depth_maps" / "00000001.pfm", np.ones((48, 60), np.float32))
    with pytest.raises(
        MVSFormatError,
        match=r"00000001\.pfm: depth map is 60x48, the image 00000001\.jpg "
        r"is 64x48",
    ):
        ds[0]
    write_pfm(tmp_path / "s" / "rendered_depth_maps" / "00000003.pfm", np.full((48, 64), 20.0, np.float32))
    with pytest.raises(
        MVSFormatError,
        match=r"00000003\.pfm: reference mask is empty: no depth in "
        r"\[6, 12\.4\]",
    ):
        ds[3]
    # Cameras are parsed when the dataset is built, so a bad one fails before any sample is drawn.
    write_cam(
        tmp_path / "s" / "cams" / "00000002_cam.txt",
        Camera(np.eye(4), np.eye(3), depth_min=6.0, depth_interval=0.1, depth_num=64),
    )
    with pytest.raises(MVSFormatError, match=r"00000002_cam\.txt: BlendedMVS camera needs depth_max"):
        BlendedMVSDataset(tmp_path, ["s"], num_views_net=3, num_gc_views=2)
    (tmp_path / "s" / "cams" / "00000001_cam.txt").write_text("extrinsic\n1 0 0\n")
    with pytest.raises(MVSFormatError, match=r"00000001_cam\.txt, line 2: expected 4 numbers"):
        BlendedMVSDataset(tmp_path, ["s"], num_views_net=3, num_gc_views=2)
    (tmp_path / "s" / "blended_images" / "00000004.jpg").unlink()
    with pytest.raises(MVSFormatError, match=r"s/cams/pair\.txt: 1 listed view id\(s\) have no image file"):
        BlendedMVSDataset(tmp_path, ["s"], num_views_net=3, num_gc_views=2)
    (tmp_path / "empty.txt").write_text("\n")
    with pytest.raises(MVSFormatError, match=r"empty\.txt: no scene names"):
        BlendedMVSDataset(tmp_path, tmp_path / "empty.txt")


@pytest.mark.parametrize(("net", "gc", "views"), [(3, 4, 5), (5, 2, 5), (4, 3, 4), (2, 0, 2)])
def test_blended_view_counts(tmp_path, net, gc, views):
    make_blended(tmp_path, "s", num_views=7)
    ds = BlendedMVSDataset(tmp_path, ["s"], num_views_net=net, num_gc_views=gc)
    assert len(ds) == (6 if views > 3 else 7)  # the last view lists 2 sources only
    sample = ds[1]
    assert sample["view_ids"].tolist() == [(1 + k) % 7 for k in range(views)]
    assert sample["imgs"].shape == (net, 3, 48, 64)
    assert sample["intrinsics"].shape == (views, 3, 3) and sample["extrinsics"].shape == (views, 4, 4)
    assert sample["intrinsics"][views - 1, 0, 0] == 60.0 + (views % 7)
    src = sample["src_depths"]["stage3"]
    assert src.shape == (gc, 48, 64)
    for j in range(gc):
        assert torch.equal(src[j], torch.from_numpy(_blended_depth(2 + j, 48, 64)))


def test_blended_reads_only_what_it_needs(tmp_path):
    make_blended(tmp_path, "s", num_views=7)
    wide = BlendedMVSDataset(tmp_path, ["s"], num_views_net=5, num_gc_views=2)  # ref 0: images of 0-4, GT 0-2
    deep = BlendedMVSDataset(tmp_path, ["s"], num_views_net=2, num_gc_views=4)  # ref 0: images of 0-1, GT 0-4
    before = wide[0], deep[0]
    depth = tmp_path / "s" / "rendered_depth_maps" / "00000004.pfm"
    image = tmp_path / "s" / "blended_images" / "00000004.jpg"
    kept = depth.read_bytes()
    depth.write_bytes(b"Pf\n")
    assert torch.equal(wide[0]["src_depths"]["stage1"], before[0]["src_depths"]["stage1"])  # not read
    with pytest.raises(MVSFormatError, match=r"00000004\.pfm, line 1: bad PFM header"):
        deep[0]
    depth.write_bytes(kept)
    image.write_bytes(b"not a jpg")
    assert torch.equal(deep[0]["imgs"], before[1]["imgs"])  # not read
    with pytest.raises(MVSFormatError, match=r"00000004\.jpg: cannot be decoded"):
        wide[0]


def _corrupt(path: Path, how: str) -> None:
    """Cut the file in half, or overwrite it with as many zero bytes."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] if how == "truncated" else bytes(len(data)))


@pytest.mark.parametrize("how", ["truncated", "garbage"])
@pytest.mark.parametrize("workers", [0, 1])
def test_corrupt_files_name_the_file_also_from_a_worker(tmp_path, how, workers):
    make_dtu(tmp_path / "dtu", lights=(0,))
    make_blended(tmp_path / "bld", "s")
    dtu = DTUTrainDataset(tmp_path / "dtu", [1], num_views_net=2, num_gc_views=2, lights=[0])
    bld = BlendedMVSDataset(tmp_path / "bld", ["s"], num_views_net=3, num_gc_views=2)
    pfm_problem = "truncated" if how == "truncated" else "bad PFM header"
    cases = [  # (dataset, sample index, file to break, what the reader says)
        (
            dtu,
            0,
            tmp_path / "dtu" / "Rectified" / "scan1_train" / "rect_002_0_r5000.png",
            "cannot be decoded",
        ),
        (dtu, 0, tmp_path / "dtu" / "Depths_raw" / "scan1" / "depth_map_0002.pfm", pfm_problem),
        (dtu, 0, tmp_path / "dtu" / "Depths_raw" / "scan1" / "depth_visual_0000.png", "cannot be decoded"),
        (bld, 1, tmp_path / "bld" / "s" / "blended_images" / "00000002.jpg", "cannot be decoded"),
        (bld, 1, tmp_path / "bld" / "s" / "rendered_depth_maps" / "00000003.pfm", pfm_problem),
    ]
    for ds, index, path, problem in cases:
        original = path.read_bytes()
        _corrupt(path, how)
        pattern = re.escape(str(path)) + r"(, line \d+)?: " + problem
        if workers == 0:
            with pytest.raises(MVSFormatError, match=pattern):
                ds[index]
        else:  # re-raised in the main process as the same type, with the worker's message and traceback
            loader = DataLoader(Subset(ds, [index]), batch_size=1, num_workers=workers)
            with pytest.raises(MVSFormatError, match=r"(?s)DataLoader worker process 0.*" + pattern):
                next(iter(loader))
        path.write_bytes(original)
    assert dtu[0]["imgs"].shape[0] == 2 and bld[1]["imgs"].shape[0] == 3  # files restored


def _reprojection_scores(sample: dict, j: int, stage: str, k_factor: float = 1.0) -> tuple[float, float]:
    """Naive float64 check of the returned geometry: project the reference GT into source j at ``stage``.

    ``k_factor`` scales rows 0-1 of every K (a control). Among the valid reference pixels landing inside
    source j, returns the fraction whose depth agrees with source j's GT within 1 %, and the fraction where
    the source GT lies more than 1 % *behind* the projected point, which correct geometry forbids (occlusion
    and holes in the source only make the source GT nearer or 0).
    """
    depth = sample["depth"][stage].double().numpy()
    valid = sample["mask"][stage].numpy().ravel()
    k = sample["intrinsics"].double().numpy().copy()
    k[:, :2] *= k_factor / STRIDE[stage]
    e = sample["extrinsics"].double().numpy()
    src = sample["src_depths"][stage][j - 1].double().numpy()
    h, w = depth.shape
    y, x = np.mgrid[0:h, 0:w]
    cam = np.linalg.inv(k[0]) @ np.stack([x.ravel(), y.ravel(), np.ones(h * w)]) * depth.ravel()
    in_src = (e[j] @ np.linalg.inv(e[0]) @ np.vstack([cam, np.ones(h * w)]))[:3]
    u, v = np.round((k[j] @ in_src)[:2] / in_src[2]).astype(int)
    inside = valid & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    assert inside.sum() > 0.3 * valid.sum() or k_factor != 1.0
    seen, projected = src[v[inside], u[inside]], in_src[2, inside]
    agree = np.abs(seen - projected) < 0.01 * projected
    return float(agree.mean()), float(np.mean(seen > 1.01 * projected))


def _geometry_scores(sample: dict, stage: str, k_factor: float = 1.0) -> tuple[float, float]:
    """:func:`_reprojection_scores` averaged over the GC source views."""
    views = sample["src_depths"][stage].shape[0]
    scores = np.array([_reprojection_scores(sample, j, stage, k_factor) for j in range(1, views + 1)])
    return tuple(scores.mean(axis=0))


def test_synthetic_scenes_load_end_to_end_with_consistent_geometry(tmp_path, capsys):
    """Scenes from the synthetic generator: the returned K, E and GT must agree across views. Occlusions and
    holes keep the agreement below 1 (BlendedMVS-style orbits more so); a K off by a factor 2 destroys it."""
    from gcmvs.data.synthetic.__main__ import main as synthetic

    synthetic(
        [
            "--format",
            "dtu",
            "--out",
            str(tmp_path / "dtu"),
            "--scenes",
            "1",
            "--views",
            "5",
            "--height",
            "128",
            "--width",
            "160",
            "--seed",
            "0",
        ]
    )
    ds = DTUTrainDataset(tmp_path / "dtu", [1], num_views_net=3, num_gc_views=4, lights=range(7))
    assert len(ds) == 5 * 7
    sample = ds[8]
    assert sample["imgs"].shape == (3, 3, 128, 160) and sample["src_depths"]["stage1"].shape == (4, 32, 40)
    assert sample["intrinsics"].shape == (5, 3, 3)
    assert sample["depth_values"][0] == 425.0 and sample["depth_values"].shape == (192,)
    for stage in ("stage1", "stage3"):
        agree, behind = _geometry_scores(sample, stage)
        assert agree > 0.7 and behind < 0.1, (stage, agree, behind)
        assert _geometry_scores(sample, stage, k_factor=0.5)[0] < 0.3
    torch.manual_seed(0)
    cropped = DTUTrainDataset(
        tmp_path / "dtu", [1], num_views_net=3, num_gc_views=4, lights=range(7), crop=(64, 96)
    )[8]
    assert cropped["imgs"].shape == (3, 3, 64, 96)
    agree, behind = _geometry_scores(cropped, "stage3")
    assert agree > 0.7 and behind < 0.1, (agree, behind)

    synthetic(
        [
            "--format",
            "blendedmvs",
            "--out",
            str(tmp_path / "bld"),
            "--scenes",
            "1",
            "--views",
            "5",
            "--height",
            "64",
            "--width",
            "80",
            "--seed",
            "0",
        ]
    )
    ds = BlendedMVSDataset(
        tmp_path / "bld", tmp_path / "bld" / "training_list.txt", num_views_net=4, num_gc_views=3
    )
    assert len(ds) == 5
    sample = ds[1]
    assert sample["imgs"].shape == (4, 3, 64, 80) and sample["depth_values"].shape == (128,)
    agree, behind = _geometry_scores(sample, "stage3")
    assert agree > 0.4 and behind < 0.1, (agree, behind)
    control_agree, control_behind = _geometry_scores(sample, "stage3", k_factor=0.5)
    assert control_agree < 0.15 and control_behind > 0.2
    capsys.readouterr()
