"""DTU scoring timing: ``evaluate_dtu_scans`` against DTUeval-python's ``eval.py`` on the same files, a ~1.2 M
point reconstruction against ~0.4 M STL points.

Run ``python -m benchmarks.bench_evaluation --dtueval DTUEVAL_CHECKOUT [--repeats N] [--recon-points N]
[--whole-command]`` (``pip install -e '.[bench]'`` for ``scikit-learn``, which ``eval.py`` searches neighbours
with). ``DTUEVAL_CHECKOUT`` is a checkout of jzhangbs/DTUeval-python; without ``--dtueval`` only gcmvs is
timed.

The scene: a wavy 190 × 190 mm surface as STL ground truth (a jittered 0.3 mm grid, ~0.4 M points) with its
observation mask and a ground plane. The reconstruction is ~1 M noisy samples of the surface from six
"views" (each a jittered raster listed row by row, the order fused clouds list points in), with a hole so
that completeness is not trivial, plus ~0.2 M points outside the mask (a wider table, floating outliers).

Both sides read the same files from a temporary folder in the DTU evaluation layout (``Points/stl``,
``ObsMask``; :func:`~gcmvs.data.synthetic.evalgt.write_dtu_eval_gt`) and the reconstruction as a binary
float32 PLY (what fusion writes). ``eval.py`` runs as shipped, in this process (``runpy``, so that
interpreter start-up is not timed; its imports are warm after the first round) with the command line
``--data PLY --scan 1 --mode pcd --dataset_dir GT --vis_out_dir TMP``; nothing is shimmed. Its three
numbers are read from the line it prints last. It shuffles with an unseeded generator, so its scores move a
little between runs; they also differ from ours where it rounds voxel indices half to even and skips
MATLAB's block tiling (which :func:`~gcmvs.evaluation.evaluate_dtu` reproduces). It also writes two
visualisation PLYs, as shipped. Prints wall and CPU times (min over rounds, the two taking turns), the
speed-ups and the relative differences of the scores. Target: >= 5x faster, scores within 0.5 %.

``--whole-command`` times the commands as a user runs them instead, each in a fresh interpreter (start-up and
imports included): ``python -m gcmvs.evaluate dtu --recon DIR --gt GT --out OUT`` against ``python eval.py
...`` (the command line above, run in the checkout). Wall and CPU time (user + system of the child, all its
threads), the two taking turns, the best of ``--repeats``. Target: >= 10x faster.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import resource
import runpy
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.timing import interleaved_best, load_average
from gcmvs.data.synthetic.evalgt import OBS_MARGIN_MM, OBS_RES_MM, observed_volume, write_dtu_eval_gt
from gcmvs.evaluation.dtu import RECON_NAME, evaluate_dtu_scans
from gcmvs.fusion import write_ply

HALF_MM = 95.0
VIEWS = 6
GT_SPACING_MM = 0.3
SCAN = 1
SCORES = ("acc", "comp", "overall")


def _height(xy: np.ndarray) -> np.ndarray:
    return 12 * np.sin(xy[:, 0] / 17) * np.cos(xy[:, 1] / 23) + 0.002 * xy[:, 0] ** 2


def _view_samples(rng: np.random.Generator, count: int, half: float) -> np.ndarray:
    """[~count, 2] jittered raster of the square [-half, half]², row by row: the order a fused cloud lists
    one view's points in (pixel order)."""
    step = 2 * half / np.sqrt(count)
    ticks = np.arange(-half, half, step) + rng.uniform(0, step)
    xy = np.stack(np.meshgrid(ticks, ticks, indexing="ij"), -1).reshape(-1, 2)
    return xy + rng.uniform(-step / 2, step / 2, xy.shape)


def make_scene(recon_points: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reconstruction [N, 3], the STL points [M, 3] and the ground plane [4] (module docstring)."""
    rng = np.random.default_rng(seed)
    ticks = np.arange(-HALF_MM, HALF_MM, GT_SPACING_MM)
    xy = np.stack(np.meshgrid(ticks, ticks, indexing="ij"), -1).reshape(-1, 2)
    xy = xy + rng.uniform(-0.04, 0.04, xy.shape)  # jitter < (0.3 - 0.2) / 2: keeps the STL 0.2 mm-reduced
    stl = np.c_[xy, _height(xy)]
    _, bb = observed_volume(stl, OBS_RES_MM, OBS_MARGIN_MM)
    plane = np.array([0.0, 0.02, 1.0, 6.0])  # a slanted table: part of the surface lies below it
    n_surface = int(recon_points * 5 / 6)
    surface = np.concatenate([_view_samples(rng, n_surface // VIEWS, HALF_MM) for _ in range(VIEWS)])
    surface = surface[np.hypot(surface[:, 0] - 30, surface[:, 1] + 20) > 25]  # an unreconstructed hole
    surface = np.c_[surface, _height(surface) + 0.15] + rng.normal(0, 0.25, (len(surface), 3))
    n_table = (recon_points - len(surface)) * 3 // 4
    table_xy = _view_samples(rng, 4 * n_table, 2.5 * HALF_MM)
    table_xy = table_xy[np.abs(table_xy).max(axis=1) > HALF_MM + 25][:n_table]
    table = np.c_[table_xy, np.full(len(table_xy), -40.0)] + rng.normal(0, 0.3, (len(table_xy), 3))
    floating = rng.uniform(bb[0] - 30, bb[1] + 30, (recon_points - len(surface) - len(table), 3))
    return np.concatenate([surface, table, floating]), stl, plane


def _dtueval_argv(script: Path, ply: Path, gt_root: Path, out: Path) -> list[str]:
    return [
        str(script),
        "--data",
        str(ply),
        "--scan",
        str(SCAN),
        "--mode",
        "pcd",
        "--dataset_dir",
        str(gt_root),
        "--vis_out_dir",
        str(out),
    ]


def _printed_scores(stdout: str) -> dict[str, float]:
    """``eval.py``'s accuracy, completeness and overall: the three numbers it prints last."""
    return dict(zip(SCORES, map(float, stdout.split()[-3:]), strict=True))


def dtueval(checkout: Path, ply: Path, gt_root: Path, out: Path) -> dict[str, float]:
    """Run DTUeval-python's ``eval.py`` (pcd mode) on ``ply``; its accuracy, completeness and overall."""
    script = checkout / "eval.py"
    argv = _dtueval_argv(script, ply, gt_root, out)
    printed, saved = io.StringIO(), sys.argv
    sys.argv = argv
    try:
        with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(io.StringIO()):  # tqdm
            runpy.run_path(str(script), run_name="__main__")
    except ModuleNotFoundError as err:
        raise SystemExit(
            f"{script}: cannot import {err.name!r}; install the benchmark extra: pip install -e '.[bench]'"
        ) from None
    finally:
        sys.argv = saved
    return _printed_scores(printed.getvalue())


def _timed(command: list[str], cwd: Path | None = None) -> tuple[tuple[float, float], str]:
    """Wall and CPU seconds (user + system of the child, all threads) of a command, and its stdout."""
    start, before = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run(command, cwd=cwd, capture_output=True, text=True)
    wall, after = time.perf_counter() - start, resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode:
        tail = done.stderr.strip().splitlines()[-1:] or ["no output"]
        raise SystemExit(f"{' '.join(command[:4])} ... failed (exit {done.returncode}): {tail[0]}")
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    return (wall, cpu), done.stdout


def whole_commands(
    checkout: Path | None, ply: Path, gt_root: Path, tmp: Path, repeats: int
) -> tuple[dict[str, tuple[float, float]], dict[str, dict[str, float]]]:
    """Best wall and CPU seconds of each command over ``repeats`` rounds (taking turns), and their scores."""
    out = tmp / "ours"
    commands = {
        "ours": lambda: _timed(
            [sys.executable, "-m", "gcmvs.evaluate", "dtu", "--recon", str(ply.parent), "--gt", str(gt_root)]
            + ["--out", str(out)]
        )
    }
    if checkout is not None:
        argv = _dtueval_argv(Path("eval.py"), ply, gt_root, tmp)
        commands["ref"] = lambda: _timed([sys.executable, *argv], cwd=checkout)
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in commands}
    printed = {}
    for _ in range(repeats):
        for name, run in commands.items():
            spent, printed[name] = run()
            times[name].append(spent)
    scores = {}
    if "ref" in commands:
        scores["ref"] = _printed_scores(printed["ref"])
    with (out / "dtu_scores.csv").open() as f:
        row = next(r for r in csv.DictReader(f) if r["scan"] == str(SCAN))
    scores["ours"] = {k: float(v) if k in SCORES else int(v) for k, v in row.items() if k != "scan"}
    best = {name: (min(w for w, _ in t), min(c for _, c in t)) for name, t in times.items()}
    return best, scores


def _cells(t: tuple[float, float]) -> str:
    return f"{t[0]:6.2f} s wall {t[1]:6.2f} s CPU"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dtueval", type=Path, help="a DTUeval-python checkout to time against")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--recon-points", type=int, default=1_200_000)
    parser.add_argument(
        "--whole-command", action="store_true", help="time both commands as subprocesses, start-up included"
    )
    args = parser.parse_args()
    if args.dtueval and not (args.dtueval / "eval.py").is_file():
        raise SystemExit(
            f"{args.dtueval / 'eval.py'}: not found; --dtueval must be a checkout of DTUeval-python"
        )
    recon, stl, plane = make_scene(args.recon_points)
    with tempfile.TemporaryDirectory() as tmp:
        gt_root, ply = Path(tmp) / "gt", Path(tmp) / "recon" / RECON_NAME.format(scan=SCAN)
        write_dtu_eval_gt(gt_root, SCAN, stl, plane)
        write_ply(ply, recon, np.zeros(recon.shape, np.uint8))
        print(f"reconstruction {len(recon):,} points, STL {len(stl):,} points; {load_average()}")
        if args.whole_command:
            checkout = args.dtueval.resolve() if args.dtueval else None
            times, out = whole_commands(checkout, ply, gt_root, Path(tmp), args.repeats)
            _report(times, out, args.repeats, "python -m gcmvs.evaluate dtu", "python eval.py")
            return
        fns = {"ours": lambda: evaluate_dtu_scans({SCAN: ply}, gt_root, [SCAN])[0]}
        if args.dtueval:
            fns["ref"] = lambda: dtueval(args.dtueval.resolve(), ply, gt_root, Path(tmp))
        else:
            print("no --dtueval checkout given: timing gcmvs only")
        out: dict = {}
        times = interleaved_best(
            {name: (lambda name=name, fn=fn: out.__setitem__(name, fn())) for name, fn in fns.items()},
            args.repeats,
            warmup=False,
        )
    _report(times, out, args.repeats, "evaluate_dtu_scans", "DTUeval-python")


def _report(times: dict, out: dict, repeats: int, ours_name: str, ref_name: str) -> None:
    ours = out["ours"]
    print(
        f"  {ours_name:30s}  {_cells(times['ours'])}  acc {ours['acc']:.5f}  comp {ours['comp']:.5f}  "
        f"overall {ours['overall']:.5f}  ({ours['n_points']:,} points after the 0.2 mm reduction)"
    )
    if "ref" not in out:
        return
    ref = out["ref"]
    print(
        f"  {ref_name:30s}  {_cells(times['ref'])}  acc {ref['acc']:.5f}  comp {ref['comp']:.5f}  "
        f"overall {ref['overall']:.5f}"
    )
    (ref_wall, ref_cpu), (wall, cpu) = times["ref"], times["ours"]
    diffs = "  ".join(f"{k} {100 * (ours[k] - ref[k]) / ref[k]:+.4f} %" for k in SCORES)
    print(f"  speed-up (min of {repeats}): {ref_wall / wall:.1f}x wall, {ref_cpu / cpu:.1f}x CPU")
    print(f"  relative differences (last round): {diffs}; {load_average()}")


if __name__ == "__main__":
    main()
