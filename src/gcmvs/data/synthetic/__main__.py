"""``python -m gcmvs.data.synthetic``: write a synthetic dataset in a real dataset's layout."""

from __future__ import annotations

import argparse
import time

from gcmvs.cli import HelpFormatter
from gcmvs.data.synthetic.layouts import FORMATS, generate


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m gcmvs.data.synthetic",
        formatter_class=HelpFormatter,
        description="Render textured primitives on a ground plane and write them in the exact layout of a "
        "real MVS dataset: dtu (training: Rectified/, Cameras/, Depths_raw/), dtu_test "
        "(scan*/images, cams, pair.txt, plus the evaluation ground truth Points/stl and "
        "ObsMask), blendedmvs or tnt.",
    )
    parser.add_argument("--format", choices=FORMATS, required=True, help="dataset layout to write")
    parser.add_argument("--out", required=True, help="output folder (created; existing files are replaced)")
    parser.add_argument("--scenes", type=int, default=2, help="number of scenes / DTU scans (default: 2)")
    parser.add_argument("--views", type=int, default=16, help="views per scene (default: 16)")
    parser.add_argument(
        "--height",
        type=int,
        default=128,
        help="image height; DTU: the training image height 512*s (default: 128)",
    )
    parser.add_argument(
        "--width",
        type=int,
        default=160,
        help="image width; DTU: the training image width 640*s, a multiple of 80 (default: 160)",
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed; it fixes every file (default: 0)")
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = _parser()
    args = parser.parse_args(argv)
    start = time.perf_counter()
    try:
        paths = generate(args.format, args.out, args.scenes, args.views, args.height, args.width, args.seed)
    except ValueError as err:
        parser.error(str(err))
    seconds = time.perf_counter() - start
    print(f"wrote {len(paths)} {args.format} scene(s) under {args.out} in {seconds:.1f} s")
    for p in paths:
        print(f"  {p}")


if __name__ == "__main__":
    main()
