"""``python -m gcmvs.fusion SCENE [SCENE ...] --method normal|dynamic|fusibile|gipuma [--out FILE.ply |
--out-dir DIR] [thresholds]``: fuse depth maps into point clouds.

A SCENE is a scene folder (what ``gcmvs.test`` writes: ``depth_est/``, ``confidence/``, ``cams/``,
``images/``, ``pair.txt``) or a folder of scene folders (``gcmvs.test``'s ``out_dir``, e.g. the 22 DTU test
scans at once), fused one after the other in name order (``scan1, scan4, ..., scan118``).

Each cloud goes to ``--out`` (one scene only), else to ``--out-dir`` or, without it, where the reference puts
it, ``SCENE/../{method}_fusion/``, under the scorer's name (:func:`~gcmvs.fusion.ply.ply_name`); it is written
atomically. Of several scenes, one that fails is reported on one line and the others are still fused (exit
status 1). Thresholds not given take the method's defaults (normal: GC-MVSNet ``test.py``; dynamic and
fusibile: per ``--dataset``; gipuma: GC-MVSNet ``test_dtu.sh``).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import torch

from gcmvs.cli import HelpFormatter, plain
from gcmvs.data.errors import MVSFormatError
from gcmvs.fusion.fusibile import FUSIBILE_DEFAULTS
from gcmvs.fusion.gipuma import GIPUMA_DEFAULTS, gipuma_fuse
from gcmvs.fusion.ply import ply_name
from gcmvs.fusion.scene import fuse_scene

ERRORS = (FileNotFoundError, MVSFormatError, ValueError, RuntimeError)  # one line on stderr, no traceback


def _parser() -> argparse.ArgumentParser:
    dtu = FUSIBILE_DEFAULTS["dtu"]
    p = argparse.ArgumentParser(
        prog="python -m gcmvs.fusion",
        description=plain(__doc__.split("\n\n", 1)[1]),
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "scene",
        type=Path,
        nargs="+",
        metavar="SCENE",
        help="a scene folder (depth_est/, confidence/, cams/, images/, pair.txt) or a folder of "
        "scene folders",
    )
    p.add_argument(
        "--method",
        choices=("normal", "dynamic", "fusibile", "gipuma"),
        default="normal",
        help="fusion: normal and dynamic are the reference's filters, fusibile is the paper's DTU "
        "fusion (native), gipuma runs the external fusibile executable",
    )
    out = p.add_mutually_exclusive_group()
    out.add_argument("--out", type=Path, help="output .ply of the one SCENE (default: see --out-dir)")
    out.add_argument(
        "--out-dir",
        type=Path,
        help="folder for the clouds, each under the scorer's name (default: SCENE/../{method}_fusion/)",
    )
    p.add_argument(
        "--dataset",
        choices=("dtu", "tnt"),
        default="dtu",
        help="output names and defaults; dynamic: dtu photo 0.3, thres-view 5, tnt 0.0, 10; "
        "fusibile: dtu GC-MVSNet test_dtu.sh, tnt its test.py (prob 0.01, disparity 0.25, "
        "3 views)",
    )
    p.add_argument("--device", help="cpu, cuda, cuda:1 ... (default: cuda when available)")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32", help="working precision")
    p.add_argument(
        "--thres-view",
        type=int,
        help="normal/dynamic: agreeing sources needed (default: normal 5, dynamic per --dataset)",
    )
    p.add_argument("--conf", type=float, help="normal: keep confidence > CONF (default: 0.03)")
    p.add_argument(
        "--photo-threshold", type=float, help="dynamic: keep confidence > this (default: per --dataset)"
    )
    for flag, key, what in (
        ("--prob-threshold", "prob_threshold", "depth dropped where confidence < this"),
        ("--disp-threshold", "disp_thresh", "disparity threshold in pixels"),
        ("--num-consistent", "num_consistent", "consistent views needed"),
    ):
        p.add_argument(
            flag,
            type=type(dtu[key]),
            help=f"fusibile/gipuma: {what} (default: fusibile {dtu[key]} with --dataset dtu, "
            f"{FUSIBILE_DEFAULTS['tnt'][key]} with tnt; gipuma {GIPUMA_DEFAULTS[key]})",
        )
    p.add_argument(
        "--normal-threshold",
        type=float,
        help=f"fusibile: normal angle threshold in degrees, >= 180 disables it (default: "
        f"{dtu['normal_thresh']:g}, the wrapper's; its normals are fake)",
    )
    p.add_argument(
        "--depth-min",
        type=float,
        help=f"fusibile: smallest reference depth used (default: {dtu['depth_min']:g})",
    )
    p.add_argument(
        "--depth-max",
        type=float,
        help=f"fusibile: largest reference depth used (default: {dtu['depth_max']:g})",
    )
    p.add_argument("--fusibile", help="gipuma: the fusibile executable (default: $GCMVS_FUSIBILE)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    return _parser().parse_args(argv)


def _natural(path: Path) -> list:
    """Sort key of a folder name with its numbers by value (scan4 before scan10)."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def scene_folders(paths: list[Path]) -> list[Path]:
    """The scene folders ``paths`` name: a folder with ``pair.txt`` or ``depth_est/`` is a scene; any other
    folder stands for the scene folders it holds, in name order.

    Raises:
        FileNotFoundError: naming a path that is neither.
    """
    scenes = []
    for path in paths:
        path = path.resolve()
        if (path / "pair.txt").is_file() or (path / "depth_est").is_dir():
            scenes.append(path)
            continue
        if not path.is_dir():
            raise FileNotFoundError(f"{path}: no such folder")
        found = sorted((p for p in path.iterdir() if (p / "pair.txt").is_file()), key=_natural)
        if not found:
            raise FileNotFoundError(f"{path}: not a scene folder (no pair.txt, no depth_est/) and holds none")
        scenes += found
    return list(dict.fromkeys(scenes))


def _outputs(args: argparse.Namespace, scenes: list[Path]) -> list[Path]:
    """Where each scene's cloud goes; checked before any fusion starts."""
    if args.out is not None:
        if len(scenes) > 1:
            raise ValueError(f"--out names one file but {len(scenes)} scenes are given: pass --out-dir")
        return [args.out]
    outs = [
        (args.out_dir or scene.parent / f"{args.method}_fusion") / ply_name(scene.name, args.dataset)
        for scene in scenes
    ]
    for i, out in enumerate(outs):
        if out in outs[:i]:
            raise ValueError(f"{scenes[outs.index(out)]} and {scenes[i]} would both write {out}")
    return outs


def _fuse(args: argparse.Namespace, scene: Path, out: Path, progress: bool) -> str:
    """Fuse ``scene`` into ``out``; the line that says what was written."""
    fusibile = {
        "prob_threshold": args.prob_threshold,
        "disp_thresh": args.disp_threshold,
        "num_consistent": args.num_consistent,
    }
    if args.method == "gipuma":
        params = {k: GIPUMA_DEFAULTS[k] if v is None else v for k, v in fusibile.items()}
        return f"the external fusibile -> {gipuma_fuse(scene, out, fusibile=args.fusibile, **params)}"
    if args.method == "normal":
        params = {"conf": args.conf, "thres_view": args.thres_view}
    elif args.method == "dynamic":
        params = {
            "dataset": args.dataset,
            "photo_threshold": args.photo_threshold,
            "thres_view": args.thres_view,
        }
    else:
        params = {
            "dataset": args.dataset,
            **fusibile,
            "normal_thresh": args.normal_threshold,
            "depth_min": args.depth_min,
            "depth_max": args.depth_max,
        }
    cloud = fuse_scene(
        scene, args.method, args.device, dtype=getattr(torch, args.dtype), progress=progress, **params
    )
    cloud.write(out)
    return f"{len(cloud.points)} points from {len(cloud.kept)} views -> {out}"


def run(args: argparse.Namespace) -> list[Path]:
    """Fuse every scene of the command line; the clouds written.

    One scene: its errors are raised. Several: a bar over the scenes, one line per scene (its cloud or its
    error), the others fused after a failure; then a RuntimeError naming the failed scenes."""
    scenes = scene_folders(args.scene)
    outs = _outputs(args, scenes)
    if len(scenes) == 1:
        print(_fuse(args, scenes[0], outs[0], progress=not args.quiet))
        return outs
    from tqdm import tqdm

    failed = []
    bar = tqdm(
        list(zip(scenes, outs, strict=True)), desc=f"{args.method} fusion", unit="scene", disable=args.quiet
    )
    for scene, out in bar:
        bar.set_postfix_str(scene.name)
        try:
            tqdm.write(f"{scene.name}: {_fuse(args, scene, out, progress=False)}")
        except ERRORS as err:
            failed.append(scene.name)
            tqdm.write(f"gcmvs.fusion: error: {scene.name}: {err}", file=sys.stderr)
    if failed:
        raise RuntimeError(f"{len(failed)} of {len(scenes)} scenes failed: {', '.join(failed)}")
    return outs


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    try:
        run(args)
    except ERRORS as err:
        print(f"gcmvs.fusion: error: {err}", file=sys.stderr)
        raise SystemExit(1) from None


if __name__ == "__main__":
    main()
