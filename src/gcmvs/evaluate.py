"""``python -m gcmvs.evaluate {dtu,blendedmvs,tnt,tnt-package} ...``: score reconstructions and depth maps.

``dtu`` scores ``mvsnet{scan:03d}_l3.ply`` point clouds (the names the DTU MATLAB driver reads) with the
official protocol (:mod:`gcmvs.evaluation.dtu`), prints the per-scan table and writes ``dtu_scores.csv`` and
``dtu_scores.md`` into ``--out``. ``blendedmvs`` scores the ``gcmvs.test`` depth maps of the validation scenes
(:mod:`gcmvs.evaluation.blendedmvs`) into ``blendedmvs_scores.json``. ``tnt`` scores ``{scene}.ply`` clouds of
the Tanks and Temples training scenes (:mod:`gcmvs.evaluation.tnt`) into ``tnt_scores.csv`` and
``tnt_scores.md``; ``tnt-package`` writes the online submission of the intermediate and advanced scenes
(``{scene}.ply`` and ``{scene}.log``). Errors print one line on stderr and exit with status 1.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

from gcmvs.cli import HelpFormatter, plain
from gcmvs.data.io import EVAL_NUM_DEPTH

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m gcmvs.evaluate",
        description=plain(__doc__.splitlines()[0]),
        formatter_class=HelpFormatter,
    )
    sub = parser.add_subparsers(dest="benchmark", required=True)
    dtu = sub.add_parser(
        "dtu",
        help="DTU point clouds: accuracy, completeness, overall (mm)",
        description="Score DTU point clouds as the official MATLAB evaluation does.",
    )
    dtu.add_argument(
        "--recon", required=True, help="folder holding mvsnet{scan:03d}_l3.ply files, or a glob of such files"
    )
    dtu.add_argument(
        "--gt",
        required=True,
        help="DTU evaluation root, holding Points/stl/stl{scan:03d}_total.ply and "
        "ObsMask/{ObsMask{scan}_10,Plane{scan}}.mat",
    )
    dtu.add_argument(
        "--scans", type=int, nargs="+", help="scans to score (default: every reconstruction found)"
    )
    dtu.add_argument("--out", required=True, help="folder for dtu_scores.csv and dtu_scores.md (created)")
    dtu.add_argument(
        "--max-dist",
        type=float,
        default=20.0,
        help="distances at or above this are outliers, dropped from the means (default: 20 mm)",
    )
    dtu.add_argument(
        "--no-downsample",
        action="store_true",
        help="skip the 0.2 mm minimum-spacing reduction of the reconstructions",
    )
    dtu.add_argument("--seed", type=int, default=0, help="seed of the reduction's random order (default: 0)")
    bld = sub.add_parser(
        "blendedmvs",
        help="BlendedMVS depth maps: EPE, e1, e3 in depth intervals",
        description="Score gcmvs.test depth maps against BlendedMVS ground truth (Darmon et "
        "al.: 576x768, per image, then averaged).",
    )
    bld.add_argument("--pred", required=True, help="the gcmvs.test out_dir ({scene}/depth_est/*.pfm)")
    bld.add_argument("--root", required=True, help="BlendedMVS root ({scene}/rendered_depth_maps, cams)")
    bld.add_argument(
        "--scenes",
        default="validation_list.txt",
        help="list file under --root, one scene per line (default: %(default)s)",
    )
    bld.add_argument(
        "--num-depth",
        type=int,
        default=EVAL_NUM_DEPTH,
        help="planes of the depth range: the interval is (max - min) / this (default: 128)",
    )
    bld.add_argument("--out", required=True, help="folder for blendedmvs_scores.json (created)")
    tnt = sub.add_parser(
        "tnt",
        help="Tanks and Temples training scenes: precision, recall, F-score at tau",
        description="Align and score Tanks and Temples point clouds as the official "
        "toolbox's run.py does (crop volume, tau/2 voxels, distances both "
        "ways).",
    )
    tnt.add_argument(
        "--recon",
        required=True,
        help="a folder of {scene}.ply files (the leaderboard's names), a glob of them, or one "
        ".ply file; in the reference COLMAP frame unless --traj gives their cameras",
    )
    tnt.add_argument(
        "--gt",
        required=True,
        help="one scene's ground-truth folder (the toolbox's --dataset-dir: SCENE.ply, "
        "SCENE.json crop volume, SCENE_trans.txt COLMAP -> GT, SCENE_COLMAP_SfM.log) or "
        "the folder holding such scene folders",
    )
    tnt.add_argument(
        "--scenes",
        "--scene",
        nargs="+",
        help="scenes to score (default: every reconstruction found; with --recon FILE, the "
        "scene of --gt or the file's name)",
    )
    tnt.add_argument(
        "--traj",
        help="camera log(s) of reconstructions in their own frame (a user's SfM): a .log file "
        "(one scene) or a folder of {scene}.log; aligned by the toolbox's camera RANSAC "
        "instead of starting from SCENE_trans.txt (default: none, the clouds are in the "
        "reference COLMAP frame)",
    )
    tnt.add_argument(
        "--out",
        required=True,
        help="folder for tnt_scores.csv, tnt_scores.md and per scene the precision / recall "
        "curves (.txt, .png) and the refined transform (created)",
    )
    tnt.add_argument(
        "--tau",
        type=float,
        help="one threshold for every scene, GT units (default: the toolbox's per-scene tau)",
    )
    tnt.add_argument(
        "--refine",
        action="store_true",
        help="refine the alignment with the toolbox's three ICP steps before scoring (with "
        "--traj: all of run.py)",
    )
    pkg = sub.add_parser(
        "tnt-package",
        help="Tanks and Temples online submission: {scene}.ply + {scene}.log",
        description="Collect the fused clouds and write the camera logs of the intermediate "
        "and advanced scenes into one submission folder.",
    )
    pkg.add_argument(
        "--fused",
        required=True,
        help="folder holding {scene}.ply files, or a glob of them (e.g. "
        "'outputs/tnt/*/dynamic_fusion/*.ply')",
    )
    pkg.add_argument(
        "--depth",
        required=True,
        help="the gcmvs.test out_dir: {intermediate,advanced}/{scene}/ or {scene}/ with cams/ and pair.txt",
    )
    pkg.add_argument("--out", required=True, help="the submission folder (created)")
    pkg.add_argument(
        "--scenes",
        nargs="+",
        help="scene names, or the groups 'intermediate' and 'advanced' (default: both groups)",
    )
    pkg.add_argument(
        "--overwrite",
        action="store_true",
        help="replace files of --out that hold other content (default: refuse)",
    )
    for child in sub.choices.values():
        child.formatter_class = HelpFormatter
    return parser


def _run_blendedmvs(args: argparse.Namespace) -> None:
    from gcmvs.evaluation.blendedmvs import score_blendedmvs, write_blendedmvs_scores

    scores = score_blendedmvs(args.pred, args.root, args.scenes, args.num_depth)
    path = write_blendedmvs_scores(scores, args.out)
    print(
        f"EPE {scores['epe_intervals']:.4f} intervals, e1 {scores['e1_pct_above_1_interval']:.2f} %, "
        f"e3 {scores['e3_pct_above_3_intervals']:.2f} % over {scores['n_images']} images; {path}"
    )


def _scan_bar(total: int):
    """A tqdm bar on a terminal; none (a null context) where stderr is not one (logs, pipes), and then tqdm,
    ~0.05 s of the command's start-up, is not imported."""
    if not sys.stderr.isatty():
        return contextlib.nullcontext()
    from tqdm import tqdm

    return tqdm(total=total, desc="dtu", unit="scan", file=sys.stderr)


def _run_dtu(args: argparse.Namespace) -> None:
    from gcmvs.evaluation.dtu import (
        evaluate_dtu_scans,
        find_reconstructions,
        format_scores_markdown,
        write_scores_csv,
        write_scores_markdown,
    )

    if not Path(args.gt).is_dir():
        raise FileNotFoundError(f"--gt {args.gt}: DTU evaluation root not found")
    paths = find_reconstructions(args.recon, args.scans)
    start = time.perf_counter()
    with _scan_bar(len(paths)) as bar:

        def done(row: dict) -> None:
            if bar is not None:
                bar.set_postfix(scan=row["scan"], overall=f"{row['overall']:.4f}")
                bar.update()

        downsample = None if args.no_downsample else 0.2
        rows = evaluate_dtu_scans(
            paths, args.gt, max_dist=args.max_dist, downsample=downsample, seed=args.seed, on_scan=done
        )
    out = Path(args.out)
    write_scores_csv(rows, out / "dtu_scores.csv")
    write_scores_markdown(rows, out / "dtu_scores.md")
    print(format_scores_markdown(rows), end="")
    print(
        f"{len(rows)} scan(s) in {time.perf_counter() - start:.1f} s; scores in {out / 'dtu_scores.csv'} "
        f"and {out / 'dtu_scores.md'}"
    )


def _tnt_clouds(recon: str, scenes: list[str] | None, gt_scene: str | None) -> dict[str, Path]:
    """``{scene: .ply}`` to score: ``--recon`` as a folder or glob (named by file) or one file (named by
    ``--scene``, the ``--gt`` scene folder or its stem), restricted to the scenes asked for."""
    from gcmvs.evaluation.tnt import find_clouds

    wanted = scenes or ([gt_scene] if gt_scene else None)
    if gt_scene and scenes and set(scenes) != {gt_scene}:
        raise ValueError(f"--gt is the folder of {gt_scene}, but --scenes names {', '.join(scenes)}")
    found = find_clouds(recon)
    if Path(recon).is_file():
        if wanted and len(wanted) != 1:
            raise ValueError(f"--recon {recon} is one file, but {len(wanted)} scenes are asked for")
        return {wanted[0] if wanted else Path(recon).stem: Path(recon)}
    missing = [s for s in wanted or () if s not in found]
    if missing:
        names = ", ".join(f"{s}.ply" for s in missing)
        present = ", ".join(p.name for p in found.values()) or "no .ply files"
        raise FileNotFoundError(
            f"{recon}: no reconstruction of {', '.join(missing)} (looked for {names}; found {present})"
        )
    if not found:
        raise FileNotFoundError(f"{recon}: no {{scene}}.ply reconstructions found")
    return {s: found[s] for s in wanted} if wanted else found


def _tnt_logs(traj: str | None, scenes: list[str]) -> dict[str, Path]:
    """``{scene: .log}`` from ``--traj``: one file (one scene) or a folder of ``{scene}.log``."""
    if traj is None:
        return {}
    if Path(traj).is_file():
        if len(scenes) != 1:
            raise ValueError(
                f"--traj {traj} is one camera log, but {len(scenes)} scenes are scored "
                f"({', '.join(scenes)}); give a folder of SCENE.log files"
            )
        return {scenes[0]: Path(traj)}
    if not Path(traj).is_dir():
        raise FileNotFoundError(f"--traj {traj}: no such camera log or folder")
    logs = {s: Path(traj) / f"{s}.log" for s in scenes}
    missing = [p.name for p in logs.values() if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"--traj {traj}: no camera log {', '.join(missing)}")
    return logs


def _run_tnt(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from gcmvs.evaluation.tnt import evaluate_tnt_scenes, format_tnt_markdown, resolve_gt, write_tnt_scores

    gt_root, gt_scene = resolve_gt(args.gt)
    clouds = _tnt_clouds(args.recon, args.scenes, gt_scene)
    logs = _tnt_logs(args.traj, list(clouds))
    start = time.perf_counter()
    with tqdm(total=len(clouds), desc="tnt", unit="scene", disable=None, file=sys.stderr) as bar:

        def done(row: dict) -> None:
            bar.set_postfix(scene=row["scene"], fscore=f"{100 * row['fscore']:.2f}")
            bar.update()

        rows = evaluate_tnt_scenes(
            clouds, gt_root, tau=args.tau, refine=args.refine, logs=logs, on_scene=done
        )
    csv_path, md_path = write_tnt_scores(rows, args.out)
    print(format_tnt_markdown(rows), end="")
    print(
        f"{len(rows)} scene(s) in {time.perf_counter() - start:.1f} s (precision, recall, F in %); scores "
        f"in {csv_path} and {md_path}, curves and transforms beside them"
    )


def _run_tnt_package(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from gcmvs.evaluation.tnt import find_clouds, package_submission, select_scenes

    scenes = select_scenes(args.scenes)
    with tqdm(total=len(scenes), desc="tnt-package", unit="scene", disable=None, file=sys.stderr) as bar:
        rows = package_submission(
            find_clouds(args.fused),
            args.depth,
            args.out,
            scenes,
            overwrite=args.overwrite,
            on_scene=lambda row: bar.update(),
        )
    for r in rows:
        print(f"{r['scene']}: {r['n_points']} points ({r['ply']}), {r['n_views']} poses ({r['log']})")
    print(f"{len(rows)} scene(s) in {args.out}")


_RUNNERS = {"dtu": _run_dtu, "blendedmvs": _run_blendedmvs, "tnt": _run_tnt, "tnt-package": _run_tnt_package}


def main(argv: list[str] | None = None) -> None:
    args = _parser().parse_args(argv)
    try:
        _RUNNERS[args.benchmark](args)
    except (OSError, ValueError) as err:  # FileNotFoundError, MVSFormatError and bad values
        print(f"gcmvs.evaluate: error: {err}", file=sys.stderr)
        raise SystemExit(1) from None


if __name__ == "__main__":
    main()
