"""``python -m gcmvs.demo``: build the synthetic demo datasets and a preview figure.

Steps (each a function, so later steps such as training and evaluation can be appended to :func:`main`):

1. :func:`prepare_datasets` writes ``dtu_train``, ``dtu_test`` (with the DTU evaluation ground truth),
   ``blendedmvs`` and ``tnt`` under the cache folder. A dataset is generated in a hidden ``.partial`` folder,
   gets a completion marker last, and is then renamed into place; a folder whose marker is missing or
   describes other settings is regenerated, so a half-written dataset is never reused.
2. :func:`write_preview` draws a few images, their ground-truth depth maps and the DTU camera layout around
   the scanned object.
3. :func:`train_steps` composes the training config (``conf/train.yaml``: GC-MVSNet, GC-weighted
   cross-entropy, the paper's GC penalty) and runs a few optimiser steps on the synthetic DTU scans,
   printing the loss, the depth error and the mean penalty: the whole path from files to gradients.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np
import open3d as o3d
from matplotlib.axes import Axes
from matplotlib.figure import Figure  # a bare Figure renders with Agg: no pyplot, no global backend state

from gcmvs.data.datasets import crop_raw_depth
from gcmvs.data.io import read_cam, read_depth, read_image
from gcmvs.data.synthetic import GENERATOR_VERSION, generate
from gcmvs.data.synthetic.evalgt import atomic_path

__all__ = ["DEMO_DATASETS", "main", "prepare_datasets", "write_preview"]

MARKER = ".complete"
CONF_DIR = Path(__file__).resolve().parents[2] / "conf"
# name -> generate() settings; dtu_train and dtu_test share the seed, so they hold the same scans.
DEMO_DATASETS = {
    "dtu_train": {"fmt": "dtu", "scenes": 2, "views": 16, "height": 128, "width": 160},
    "dtu_test": {"fmt": "dtu_test", "scenes": 2, "views": 16, "height": 128, "width": 160},
    "blendedmvs": {"fmt": "blendedmvs", "scenes": 2, "views": 16, "height": 128, "width": 160},
    "tnt": {"fmt": "tnt", "scenes": 2, "views": 16, "height": 128, "width": 160},
}


def _is_complete(folder: Path, settings: dict) -> bool:
    marker = folder / MARKER
    try:
        return json.loads(marker.read_text()) == settings
    except (OSError, ValueError):
        return False


def prepare_datasets(cache: Path, seed: int = 0) -> dict[str, Path]:
    """Generate every demo dataset that is not already complete under ``cache``.

    Returns:
        ``{name: dataset folder}`` for the names of :data:`DEMO_DATASETS`.
    """
    folders = {}
    for name, spec in DEMO_DATASETS.items():
        settings = {**spec, "seed": seed, "generator_version": GENERATOR_VERSION}
        folder = cache / name
        if _is_complete(folder, settings):
            print(f"[demo] {name}: reusing {folder}")
        else:
            partial = cache / f".{name}.partial"
            shutil.rmtree(partial, ignore_errors=True)
            start = time.perf_counter()
            generate(out=partial, seed=seed, **spec)
            (partial / MARKER).write_text(json.dumps(settings))  # last: the dataset is complete
            shutil.rmtree(folder, ignore_errors=True)
            partial.rename(folder)
            print(f"[demo] {name}: generated {folder} in {time.perf_counter() - start:.1f} s")
        folders[name] = folder
    return folders


def _show_depth(ax: Axes, depth: np.ndarray, title: str) -> None:
    ax.imshow(np.ma.masked_equal(depth, 0), cmap="viridis")
    ax.set_facecolor("black")
    ax.set_title(title, fontsize=8)
    ax.axis("off")


def _show_image(ax: Axes, image: np.ndarray, title: str) -> None:
    ax.imshow(image)
    ax.set_title(title, fontsize=8)
    ax.axis("off")


def write_preview(datasets: dict[str, Path], path: Path, scan: int = 1) -> Path:
    """Preview figure: DTU images under three lights, ground-truth depths, and the camera layout of one scan.

    Args:
        datasets: as returned by :func:`prepare_datasets`.
        path: the PNG to write (replaced atomically).
        scan: DTU scan to show.
    """
    dtu, dtu_test = datasets["dtu_train"], datasets["dtu_test"]
    spec = DEMO_DATASETS["dtu_train"]
    bmvs = datasets["blendedmvs"] / (datasets["blendedmvs"] / "training_list.txt").read_text().split()[0]
    tnt = next(p for p in sorted((datasets["tnt"] / "intermediate").iterdir()) if p.is_dir())

    fig = Figure(figsize=(15, 6.5))
    grid = fig.add_gridspec(2, 6)
    for col, light in enumerate((0, 3, 6)):
        image = read_image(dtu / "Rectified" / f"scan{scan}_train" / f"rect_001_{light}_r5000.png")
        _show_image(fig.add_subplot(grid[0, col]), image, f"DTU scan{scan} view 0, light {light}")
    _show_image(fig.add_subplot(grid[0, 3]), read_image(tnt / "images" / "00000000.jpg"),
                f"Tanks and Temples {tnt.parent.name}/{tnt.name} (no GT depth)")
    for col, view in enumerate((0, 1)):
        raw = read_depth(dtu / "Depths_raw" / f"scan{scan}" / f"depth_map_{view:04d}.pfm")
        _show_depth(fig.add_subplot(grid[1, col]), crop_raw_depth(raw, (spec["height"], spec["width"])),
                    f"DTU GT depth view {view} (mm)")
    _show_image(fig.add_subplot(grid[1, 2]), read_image(bmvs / "blended_images" / "00000000.jpg"),
                f"BlendedMVS {bmvs.name[:8]}...")
    _show_depth(fig.add_subplot(grid[1, 3]), read_depth(bmvs / "rendered_depth_maps" / "00000000.pfm"),
                "BlendedMVS rendered depth")

    ax = fig.add_subplot(grid[:, 4:], projection="3d")
    stl = dtu_test / "Points" / "stl" / f"stl{scan:03d}_total.ply"
    cloud = np.asarray(o3d.io.read_point_cloud(str(stl)).points)
    cloud = cloud[np.random.default_rng(0).permutation(len(cloud))[:6000]]
    ax.scatter(*cloud.T, s=0.3, c=cloud @ np.ones(3), cmap="copper", alpha=0.6)
    cams = [read_cam(p) for p in sorted((dtu_test / f"scan{scan}" / "cams").glob("*_cam.txt"))]
    centres = np.array([-c.extrinsic[:3, :3].T @ c.extrinsic[:3, 3] for c in cams])
    axes = np.array([c.extrinsic[2, :3] for c in cams])  # optical axes in world coordinates
    ax.scatter(*centres.T, c="tab:red", s=12)
    ax.quiver(*centres.T, *(150 * axes).T, color="tab:red", linewidth=0.8)
    for i, c in enumerate(centres):
        ax.text(*c, str(i), fontsize=6)
    every = np.concatenate([cloud, centres])
    ax.set_box_aspect(np.ptp(every, axis=0))
    ax.set_title(f"DTU scan{scan}: {len(cams)} cameras, STL points (mm)", fontsize=9)
    ax.tick_params(labelsize=6)

    fig.suptitle("gcmvs synthetic demo data", fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    return path


def train_steps(dtu_root: Path, steps: int, overrides: list[str] | None = None, num_views_net: int = 3,
                seed: int = 0) -> list[float]:
    """A few Adam steps of the configured pipeline on one synthetic DTU sample per step.

    Returns:
        the loss of every step.
    """
    import torch
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate
    from tqdm import tqdm

    from gcmvs.data.datasets import DTUTrainDataset

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=overrides or [])
    torch.manual_seed(seed)
    model, criterion = instantiate(cfg.model), instantiate(cfg.loss)
    data = DTUTrainDataset(dtu_root, split_scans=[1, 2], num_views_net=num_views_net,
                           num_gc_views=cfg.gc.num_gc_views, lights=[3])
    loader = torch.utils.data.DataLoader(data, batch_size=1, shuffle=True,
                                         generator=torch.Generator().manual_seed(seed))
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    bar = tqdm(zip(range(steps), loader, strict=False), total=steps, desc="[demo] training steps",
               unit="step")
    for _, batch in bar:
        outputs = model({**batch, "imgs": batch["imgs"][:, :num_views_net]})
        loss, logs = criterion(outputs, batch)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
        shown = {"loss": loss.item(), "epe_mm": logs["stage3/epe"].item()}
        if "mean_penalty" in logs:
            shown["mean_xi"] = logs["mean_penalty"].item()
        bar.set_postfix({k: f"{v:.3f}" for k, v in shown.items()})
    bar.close()
    return losses


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m gcmvs.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, default=Path("cache/demo"),
                        help="dataset folder (default: %(default)s)")
    parser.add_argument("--outputs", type=Path, default=Path("outputs/demo"),
                        help="figure folder (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=4, help="training steps to run (default: %(default)s)")
    args = parser.parse_args(argv)

    datasets = prepare_datasets(args.cache, args.seed)
    preview = write_preview(datasets, args.outputs / "preview.png")
    if args.steps > 0:
        losses = train_steps(datasets["dtu_train"], args.steps, seed=args.seed)
        print(f"[demo] GC-MVSNet, {args.steps} steps on synthetic DTU: "
              f"loss {losses[0]:.3f} -> {losses[-1]:.3f}")

    print("[demo] datasets:")
    for name, folder in datasets.items():
        print(f"  {name:<10} {folder}")
    gt = datasets["dtu_test"]
    print(f"[demo] DTU evaluation ground truth: {gt / 'Points' / 'stl'}, {gt / 'ObsMask'}")
    print(f"[demo] preview figure: {preview}")


if __name__ == "__main__":
    main()
