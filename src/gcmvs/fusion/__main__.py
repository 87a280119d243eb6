"""``python -m gcmvs.fusion SCENE_DIR --method normal|dynamic|fusibile|gipuma [--out FILE.ply] [thresholds]``.

Without ``--out`` the cloud goes where the reference puts it, ``SCENE_DIR/../{method}_fusion/`` under the
scorer's name (:func:`~gcmvs.fusion.ply.ply_name`). Thresholds not given take the method's defaults
(normal: GC-MVSNet ``test.py``; dynamic and fusibile: per ``--dataset``; gipuma: GC-MVSNet ``test_dtu.sh``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from gcmvs.data.errors import MVSFormatError
from gcmvs.fusion.fusibile import FUSIBILE_DEFAULTS
from gcmvs.fusion.gipuma import GIPUMA_DEFAULTS, gipuma_fuse
from gcmvs.fusion.ply import ply_name
from gcmvs.fusion.scene import fuse_scene


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    dtu = FUSIBILE_DEFAULTS["dtu"]
    p = argparse.ArgumentParser(prog="python -m gcmvs.fusion", description=__doc__.split("\n\n")[0])
    p.add_argument("scene", type=Path, help="scene folder: depth_est/, confidence/, cams/, images/, pair.txt")
    p.add_argument("--method", choices=("normal", "dynamic", "fusibile", "gipuma"), default="normal",
                   help="fusion (default: normal); fusibile is the paper's DTU fusion, native; gipuma runs "
                        "the external fusibile executable")
    p.add_argument("--out", type=Path, help="output .ply (default: SCENE/../{method}_fusion/<scorer name>)")
    p.add_argument("--dataset", choices=("dtu", "tnt"), default="dtu",
                   help="output name and defaults (default: dtu); dynamic: dtu photo 0.3, thres-view 5, tnt "
                        "0.0, 10; fusibile: dtu GC-MVSNet test_dtu.sh, tnt its test.py (prob 0.01, disparity "
                        "0.25, 3 views)")
    p.add_argument("--device", help="cpu, cuda, cuda:1 ... (default: cuda when available)")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32",
                   help="working precision (default: float32)")
    p.add_argument("--thres-view", type=int,
                   help="normal/dynamic: agreeing sources needed (default: normal 5, dynamic per --dataset)")
    p.add_argument("--conf", type=float, help="normal: keep confidence > CONF (default 0.03)")
    p.add_argument("--photo-threshold", type=float, help="dynamic: keep confidence > this (default per "
                                                         "--dataset)")
    p.add_argument("--prob-threshold", type=float,
                   help=f"fusibile/gipuma: depth dropped where confidence < this (default "
                        f"{dtu['prob_threshold']})")
    p.add_argument("--disp-threshold", type=float,
                   help=f"fusibile/gipuma: disparity threshold in pixels (default {dtu['disp_thresh']})")
    p.add_argument("--num-consistent", type=int,
                   help=f"fusibile/gipuma: consistent views needed (default {dtu['num_consistent']})")
    p.add_argument("--normal-threshold", type=float,
                   help=f"fusibile: normal angle threshold in degrees, >= 180 disables it (default "
                        f"{dtu['normal_thresh']:g}, the wrapper's; its normals are fake)")
    p.add_argument("--depth-min", type=float, help=f"fusibile: smallest reference depth used (default "
                                                   f"{dtu['depth_min']:g})")
    p.add_argument("--depth-max", type=float, help=f"fusibile: largest reference depth used (default "
                                                   f"{dtu['depth_max']:g})")
    p.add_argument("--fusibile", help="gipuma: the fusibile executable (default: $GCMVS_FUSIBILE)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def run(args: argparse.Namespace) -> Path:
    scene = args.scene.resolve()
    out = args.out or scene.parent / f"{args.method}_fusion" / ply_name(scene.name, args.dataset)
    fusibile = {"prob_threshold": args.prob_threshold, "disp_thresh": args.disp_threshold,
                "num_consistent": args.num_consistent}
    if args.method == "gipuma":
        params = {k: GIPUMA_DEFAULTS[k] if v is None else v for k, v in fusibile.items()}
        return gipuma_fuse(scene, out, fusibile=args.fusibile, **params)
    if args.method == "normal":
        params = {"conf": args.conf, "thres_view": args.thres_view}
    elif args.method == "dynamic":
        params = {"dataset": args.dataset, "photo_threshold": args.photo_threshold,
                  "thres_view": args.thres_view}
    else:
        params = {"dataset": args.dataset, **fusibile, "normal_thresh": args.normal_threshold,
                  "depth_min": args.depth_min, "depth_max": args.depth_max}
    cloud = fuse_scene(scene, args.method, args.device, dtype=getattr(torch, args.dtype),
                       progress=not args.quiet, **params)
    cloud.write(out)
    print(f"{len(cloud.points)} points from {len(cloud.kept)} views -> {out}")
    return out


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    try:
        run(args)
    except (FileNotFoundError, MVSFormatError, ValueError, RuntimeError) as err:
        print(f"gcmvs.fusion: error: {err}", file=sys.stderr)
        raise SystemExit(1) from None


if __name__ == "__main__":
    main()
