"""``python -m gcmvs.demo``: synthetic datasets, a preview figure, then the platform's main job on them.

Steps (each a function):

1. :func:`prepare_datasets` writes ``dtu_train`` (the training data), ``dtu_test`` (with the DTU evaluation
   ground truth), ``blendedmvs`` and ``tnt`` under the cache folder, once (``gcmvs.data.cache``: generated in
   a hidden folder, marked complete last, renamed into place; reused when complete).
2. :func:`write_preview` draws a few images, their ground-truth depth maps and the DTU camera layout around
   the scanned object.
3. :func:`train` runs ``python -m gcmvs.train +experiment=synthetic_demo`` (GC-MVSNet with the paper's GC
   penalty, CPU-sized) into a new run folder and prints where its checkpoint, ``metrics.json``, CSV log and
   depth figures are, and how the validation metrics moved over the run.
4. :func:`reconstruct` infers with that checkpoint on the DTU-test-layout scans (``gcmvs.test``'s config and
   :mod:`gcmvs.inference`), fuses the depth maps ("normal" fusion), scores the clouds against the DTU
   evaluation ground truth (:mod:`gcmvs.reconstruct`) and draws them.
5. :func:`comparison_table` prints the fused points and errors beside :data:`BEFORE` (the demo's result
   when issue 18 was filed); :class:`Clock` the wall and CPU seconds of each phase.
"""

from __future__ import annotations

import argparse
import csv
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d
from matplotlib.axes import Axes
from matplotlib.figure import Figure  # a bare Figure renders with Agg: no pyplot, no global backend state

from gcmvs.atomic import atomic_path
from gcmvs.cli import HelpFormatter, plain
from gcmvs.data.cache import ensure_synthetic, prepare_synthetic
from gcmvs.data.datasets import crop_raw_depth
from gcmvs.data.io import read_cam, read_depth, read_image
from gcmvs.runs import BEST_CHECKPOINT, CSV_LOG, run_record

__all__ = [
    "BEFORE",
    "DEMO_DATASETS",
    "comparison_table",
    "main",
    "prepare_datasets",
    "train",
    "training_data",
    "write_preview",
]

# name -> generate() settings; dtu_train and dtu_test share the seed, so they hold the same scans (the demo
# trains on scans 1-2, validates on 3 and reconstructs 1-2). dtu_train is generated under the folder name that
# gcmvs.train's data=synthetic gives these settings, and train() points the training at it, so the training
# data is generated once, here.
DEMO_DATASETS = {
    "dtu_train": {"fmt": "dtu", "scenes": 3, "views": 16, "height": 128, "width": 160},
    "dtu_test": {"fmt": "dtu_test", "scenes": 2, "views": 16, "height": 128, "width": 160},
    "blendedmvs": {"fmt": "blendedmvs", "scenes": 2, "views": 16, "height": 128, "width": 160},
    "tnt": {"fmt": "tnt", "scenes": 2, "views": 16, "height": 128, "width": 160},
}
SHOWN = ("abs_err_mm", "pct_err_above_2mm", "pct_err_above_8mm", "loss", "stage3/mean_penalty")
# What `make demo` reached when issue 18 was filed (commit 61c824e's +experiment=synthetic_demo: 40 steps,
# N = 3, 32/16/8 planes), as the issue reports it: scan -> (points after the scorer's 0.2 mm reduction, DTU
# overall error in mm). The final table prints this row beside the run's own, so that a change to the demo's
# training shows what it bought.
BEFORE = {1: (1345, 8.06), 2: (1280, 8.42)}


class Clock:
    """Wall and CPU seconds per phase of the demo; CPU counts this process and its finished children (the
    training subprocess), so on a busy machine it shows what the phase costs, not what the others took."""

    def __init__(self) -> None:
        self.phases: list[tuple[str, float, float]] = []
        self._last = self._now()

    @staticmethod
    def _now() -> tuple[float, float]:
        own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return time.perf_counter(), own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime

    def lap(self, name: str) -> None:
        """Close the phase ``name`` (it began where the previous one ended)."""
        now = self._now()
        self.phases.append((name, now[0] - self._last[0], now[1] - self._last[1]))
        self._last = now

    def summary(self) -> str:
        wall, cpu = sum(p[1] for p in self.phases), sum(p[2] for p in self.phases)
        parts = [f"{name} {w:.0f} s (CPU {c:.0f} s)" for name, w, c in self.phases]
        return f"{', '.join(parts)}; total {wall:.0f} s (CPU {cpu:.0f} s)"


def prepare_datasets(cache: Path, seed: int = 0) -> dict[str, Path]:
    """Generate every demo dataset that is not already complete under ``cache``.

    Returns:
        ``{name: dataset folder}`` for the names of :data:`DEMO_DATASETS`.
    """

    def log(message: str) -> None:
        print(f"[demo] {message}")

    others = {name: spec for name, spec in DEMO_DATASETS.items() if name != "dtu_train"}
    folders = {
        "dtu_train": ensure_synthetic(cache, seed=seed, progress=True, log=log, **DEMO_DATASETS["dtu_train"])
    }
    return folders | prepare_synthetic(cache, others, seed, progress=True, log=log)


def training_data(cache: Path, seed: int) -> list[str]:
    """The ``gcmvs.train`` overrides that make its data=synthetic the demo's ``dtu_train`` (already generated
    by :func:`prepare_datasets`)."""
    spec = DEMO_DATASETS["dtu_train"]
    keys = ("scenes", "views", "height", "width")
    return [
        f"paths.cache_dir={cache.resolve()}",
        *(f"data.{k}={spec[k]}" for k in keys),
        f"data.generator_seed={seed}",
    ]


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
    _show_image(
        fig.add_subplot(grid[0, 3]),
        read_image(tnt / "images" / "00000000.jpg"),
        f"Tanks and Temples {tnt.parent.name}/{tnt.name} (no GT depth)",
    )
    for col, view in enumerate((0, 1)):
        raw = read_depth(dtu / "Depths_raw" / f"scan{scan}" / f"depth_map_{view:04d}.pfm")
        _show_depth(
            fig.add_subplot(grid[1, col]),
            crop_raw_depth(raw, (spec["height"], spec["width"])),
            f"DTU GT depth view {view} (mm)",
        )
    _show_image(
        fig.add_subplot(grid[1, 2]),
        read_image(bmvs / "blended_images" / "00000000.jpg"),
        f"BlendedMVS {bmvs.name[:8]}...",
    )
    _show_depth(
        fig.add_subplot(grid[1, 3]),
        read_depth(bmvs / "rendered_depth_maps" / "00000000.pfm"),
        "BlendedMVS rendered depth",
    )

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
        fig.savefig(tmp, dpi=110, format="png")
    return path


def _validation_curve(run_dir: Path) -> list[dict[str, float]]:
    """Every validation row of the run's CSV log (step, epoch and the val/* columns)."""
    rows = []
    with open(run_dir / CSV_LOG, newline="") as f:
        for row in csv.DictReader(f):
            if row.get("val/abs_err_mm"):
                rows.append(
                    {
                        k.removeprefix("val/"): float(v)
                        for k, v in row.items()
                        if v and (k.startswith("val/") or k in ("step", "epoch"))
                    }
                )
    return rows


def train(run_dir: Path, overrides: list[str] | None = None) -> dict:
    """``python -m gcmvs.train +experiment=synthetic_demo`` into ``run_dir`` (a new folder).

    Returns:
        the run's ``metrics.json``; raises ``RuntimeError`` if the run failed.
    """
    command = [
        sys.executable,
        "-m",
        "gcmvs.train",
        "+experiment=synthetic_demo",
        f"hydra.run.dir={run_dir}",
        *(overrides or []),
    ]
    print(f"[demo] {' '.join(['python', *command[1:]])}")
    if subprocess.run(command).returncode != 0:
        raise RuntimeError(f"the demo training failed; see {run_dir}")
    return run_record(run_dir)


def draw_clouds(
    clouds: dict[str, np.ndarray],
    colours: dict[str, np.ndarray],
    gt: dict[str, np.ndarray],
    path: Path,
    points: int = 20000,
) -> Path:
    """Fused clouds (their colours) beside the GT points, one row per scan; the PNG is replaced atomically."""
    rng = np.random.default_rng(0)
    fig = Figure(figsize=(9, 4.2 * len(clouds)))
    for row, scan in enumerate(clouds):
        for col, (data, rgb, title) in enumerate(
            (
                (clouds[scan], colours[scan] / 255.0, f"{scan}: fused"),
                (gt[scan], None, f"{scan}: ground truth (STL)"),
            )
        ):
            ax = fig.add_subplot(len(clouds), 2, 2 * row + col + 1, projection="3d")
            pick = rng.permutation(len(data))[:points]
            style = {"c": rgb[pick]} if rgb is not None else {"c": data[pick] @ np.ones(3), "cmap": "copper"}
            ax.scatter(*data[pick].T, s=0.3, **style)
            lo, hi = gt[scan].min(axis=0), gt[scan].max(axis=0)  # one frame for both: they compare directly
            ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]))
            ax.set_box_aspect(hi - lo)
            ax.set_title(f"{title} ({len(data):,} points)", fontsize=9)
            ax.tick_params(labelsize=6)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    return path


def reconstruct(
    checkpoint: Path, dtu_test: Path, out: Path, scans: list[int], clock: Clock | None = None
) -> list[dict]:
    """Depth maps (``gcmvs.test``'s config and library, in this process), fused clouds and DTU scores
    (:func:`gcmvs.reconstruct.reconstruct_dtu`) of ``scans`` of the DTU-test-layout folder; ``clock`` gets
    the laps ``inference`` and ``fusion and scoring``."""
    from hydra import compose, initialize_config_dir

    from gcmvs.config import CONF_DIR
    from gcmvs.evaluation import load_dtu_gt, write_scores_csv, write_scores_markdown
    from gcmvs.reconstruct import reconstruct_dtu
    from gcmvs.test import run as infer

    names = ",".join(f"scan{n}" for n in scans)
    overrides = [
        f"scenes.root={dtu_test}",
        f"scenes.scenes=[{names}]",
        f"ckpt_path={checkpoint}",
        f"out_dir={out / 'depth'}",
        "scenes.max_size=[128,160]",
        "cascade.ndepths=null",  # the planes it was trained with (the checkpoint's)
    ]
    print(f"[demo] python -m gcmvs.test {' '.join(overrides)} (run in this process)")
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        infer(compose("test", overrides=overrides))
    if clock is not None:
        clock.lap("inference")
    clouds, colours = {}, {}
    print(
        "[demo] fusion: normal (lenient, for the barely trained demo model); the paper's DTU tables fuse "
        "with fusibile (python -m gcmvs.fusion SCENE --method fusibile)"
    )

    def keep(scan: int, cloud) -> None:
        clouds[f"scan{scan}"], colours[f"scan{scan}"] = cloud.points, cloud.colours

    # a scan without fused points scores NaN (gcmvs.reconstruct), and so do the means
    rows = reconstruct_dtu(
        out / "depth", scans, dtu_test, out / "fused", {"method": "normal"}, tag="[demo]", on_cloud=keep
    )
    write_scores_csv(rows, out / "dtu_scores.csv")
    write_scores_markdown(rows, out / "dtu_scores.md")
    if any(len(c) for c in clouds.values()):
        gts = {f"scan{scan}": load_dtu_gt(dtu_test, scan).stl for scan in scans}
        draw_clouds(clouds, colours, gts, out / "clouds.png")
    if clock is not None:
        clock.lap("fusion and scoring")
    return rows


def comparison_table(rows: list[dict], before: dict[int, tuple[int, float]] = BEFORE) -> list[str]:
    """The lines of the before/after table: per scan, points (after the scorer's 0.2 mm reduction) and the
    DTU overall error, and the mean overall error, for :data:`BEFORE` and for ``rows``
    (:func:`reconstruct`'s); a scan without a before value shows ``-``."""
    scans = [row["scan"] for row in rows]
    head = [h for scan in scans for h in (f"scan{scan} points", f"scan{scan} overall mm")]
    lines = ["  " + f"{'':<20}" + "".join(f"{h:>20}" for h in (*head, "mean overall mm"))]

    def line(label: str, values: list[tuple[int, float] | None]) -> str:
        cells = []
        for value in values:
            cells += [f"{value[0]:,}", f"{value[1]:.2f}"] if value else ["-", "-"]
        known = [v[1] for v in values if v]
        mean = f"{sum(known) / len(known):.2f}" if len(known) == len(values) else "-"
        return "  " + f"{label:<20}" + "".join(f"{c:>20}" for c in (*cells, mean))

    lines.append(line("before (issue 18)", [before.get(scan) for scan in scans]))
    lines.append(line("this run", [(row["n_points"], row["overall"]) for row in rows]))
    return lines


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m gcmvs.demo", description=plain(__doc__.splitlines()[0]), formatter_class=HelpFormatter
    )
    parser.add_argument("--cache", type=Path, default=Path("cache/demo"), help="dataset folder")
    parser.add_argument("--outputs", type=Path, default=Path("outputs/demo"), help="figure and run folder")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed")
    parser.add_argument("--no-train", action="store_true", help="only the datasets and the preview")
    parser.add_argument(
        "overrides", nargs="*", default=[], help="extra gcmvs.train overrides, e.g. trainer.max_epochs=2"
    )
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = _parser()
    args = parser.parse_args(argv)

    clock = Clock()
    datasets = prepare_datasets(args.cache, args.seed)
    preview = write_preview(datasets, args.outputs / "preview.png")
    print("[demo] datasets:")
    for name, folder in datasets.items():
        print(f"  {name:<10} {folder}")
    gt = datasets["dtu_test"]
    print(f"[demo] DTU evaluation ground truth: {gt / 'Points' / 'stl'}, {gt / 'ObsMask'}")
    print(f"[demo] preview figure: {preview}")
    if args.no_train:
        return
    clock.lap("datasets and preview")

    run_dir = (args.outputs / "runs" / time.strftime("%Y-%m-%d_%H-%M-%S")).resolve()
    record = train(run_dir, [*training_data(args.cache, args.seed), *args.overrides])
    clock.lap("training")
    curve = _validation_curve(run_dir)
    print("[demo] GC-MVSNet on synthetic DTU, validation after each epoch (errors: lower is better):")
    print("  " + "  ".join(f"{k:>20}" for k in ("epoch", *SHOWN)))
    for row in curve:
        print("  " + "  ".join(f"{row.get(k, float('nan')):>20.4g}" for k in ("epoch", *SHOWN)))
    first, last = curve[0]["abs_err_mm"], curve[-1]["abs_err_mm"]
    verdict = "improved" if last < first else "did NOT improve"
    print(f"[demo] validation abs_err_mm {first:.3f} -> {last:.3f} mm: {verdict} over the run")
    figures = sorted((run_dir / "images").glob("val_*.png"))
    print(f"[demo] run folder:  {run_dir}")
    print(
        f"[demo] checkpoint:  {run_dir / 'checkpoints' / 'last.ckpt'} (best: best.ckpt, "
        f"{record['monitor']} {record['best']['value']:.3f} at step {record['best']['step']})"
    )
    print(f"[demo] metrics:     {run_dir / 'metrics.json'}, CSV log {run_dir / 'csv' / 'metrics.csv'}")
    print(f"[demo] depth figure (image, GT, prediction, error, GC penalty per stage): {figures[-1]}")

    recon = run_dir / "reconstruction"
    rows = reconstruct(
        run_dir / BEST_CHECKPOINT,
        datasets["dtu_test"],
        recon,
        sorted(int(p.name.removeprefix("scan")) for p in datasets["dtu_test"].glob("scan*")),
        clock,
    )
    for row in rows:
        print(
            f"[demo] scan{row['scan']}: {row['n_points']:,} fused points; DTU accuracy "
            f"{row['acc']:.2f} mm, completeness {row['comp']:.2f} mm, overall {row['overall']:.2f} mm "
            f"(synthetic scan, demo model)"
        )
    print(f"[demo] depth maps {recon / 'depth'}, clouds {recon / 'fused'}, scores {recon / 'dtu_scores.md'}")
    if (recon / "clouds.png").is_file():
        print(f"[demo] picture of the fused clouds: {recon / 'clouds.png'}")
    print(
        "[demo] before / after: the demo when issue 18 was filed (gcmvs.demo.BEFORE) and this run "
        "(overall: lower is better)"
    )
    for line in comparison_table(rows):
        print(line)
    print(f"[demo] time: {clock.summary()}")


if __name__ == "__main__":
    main()
