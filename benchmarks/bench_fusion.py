"""Fusion timing: ``normal`` and ``dynamic`` fusion of a 49-view synthetic DTU-like scan at 432×576, gcmvs
(batched torch) against the reference implementation's own fusion functions on the same files.

Run ``python -m benchmarks.bench_fusion --reference REF_CHECKOUT [--views 49] [--repeats R] [--device D]
[--whole-command]`` (``pip install -e '.[bench]'`` for ``plyfile``, which the reference writes its clouds
with). ``REF_CHECKOUT`` is a checkout of vkvats/GC-MVSNet; without ``--reference`` only gcmvs is timed.

The scan is built once into ``cache/bench/``: the synthetic DTU test scan (cameras, images, pair.txt) with
its cameras scaled to 432×576, ray-cast depth with 0.2 % relative noise and 3 % outliers, and a confidence
that is low on outliers (the folder layout of :mod:`gcmvs.fusion.scene`, which is the reference's output
layout).

The reference runs as shipped, loaded from the checkout at run time: ``test.py::filter_depth`` (normal;
``conf`` 0.03, ``thres_view`` 5 from its command line) and ``dynamic_fusion.py::filter_depth`` (dynamic;
photometric threshold 0.3 as its DTU worker passes, ``thres_view`` 5 as ``dfusion.sh``). Shims, all at run
time and outside the checkout:

- both scripts parse ``sys.argv`` when imported: it is set to the arguments above (``test.py`` also needs
  its required ``--interval_scale``, unused by the fusion);
- ``test.py`` imports its whole network with ``from models import *`` (which needs ``einops``, unused by
  the fusion): an empty module stands in for ``models`` in ``sys.modules`` while it is imported;
- the reference writes mask PNGs next to the depth maps: it reads the scan through a temporary folder of
  symbolic links, so that the cached scan stays untouched.

Nothing else is patched (its ``np.bool`` exists again in numpy >= 2; its printing is silenced).

Each side reads the files and writes one binary PLY (gcmvs: :func:`~gcmvs.fusion.fuse_scene` then
:meth:`~gcmvs.fusion.FusedCloud.write`; the reference: its ``filter_depth``, which also writes three mask
PNGs per view, as shipped). Prints the best of R runs of each side, the speed-up, the point counts and how
close the two clouds are (nearest reference point of a sample of gcmvs points: distance, equal colour).
Target: gcmvs >= 25x faster, point counts within 1 %.

``--whole-command`` also times both sides as commands of their own, a fresh Python process per run, taking
turns: ``python -m gcmvs.fusion SCAN --method M --out F.ply`` (its default thresholds, given explicitly)
against this module's ``--run-reference M`` (the same shims and ``filter_depth`` call, with every module the
reference scripts import, in a process of its own), and ``python -c "import torch"``, the start-up floor of
any torch program here. Target: gcmvs >= 15x faster.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

# The rest of gcmvs, torch and scipy are imported where used: ``--run-reference`` (the reference's side of
# ``--whole-command``) then loads only what the reference itself imports.

ROOT = Path(__file__).resolve().parents[1]  # the repository: where the commands of --whole-command run
CACHE = ROOT / "cache" / "bench"
HEIGHT, WIDTH = 432, 576
BASE = (128, 160)  # the synthetic DTU test scan's training size: its test images are 300×400
NOISE, OUTLIERS = 0.002, 0.03
SETTINGS = {"normal": {"conf": 0.03, "thres_view": 5}, "dynamic": {"photo_threshold": 0.3, "thres_view": 5}}
SAMPLE = 100_000  # gcmvs points whose nearest reference point is looked up


# ------------------------------------------------------------------------------------------------------------
# the scan


def build_scan(
    views: int,
    seed: int = 0,
    height: int = HEIGHT,
    width: int = WIDTH,
    noise: float = NOISE,
    background: bool = False,
) -> Path:
    """The fusion input folder (scene layout of :mod:`gcmvs.fusion.scene`) at ``height×width`` with relative
    depth ``noise``, built once; ``background``: the pixels off the object get random depths (a network
    predicts a depth everywhere) instead of none."""
    import cv2
    import torch

    from gcmvs.data.cache import ensure_synthetic
    from gcmvs.data.io import read_cam, read_image, read_pair, write_cam, write_image, write_pair, write_pfm
    from gcmvs.data.synthetic import Renderer, synthetic_scene
    from gcmvs.geometry import scale_intrinsics

    tag = ("" if noise == NOISE else f"_noise{noise:g}") + ("_background" if background else "")
    folder = CACHE / f"fusion_dtu_{views}v_{height}x{width}_seed{seed}{tag}" / "scan1"
    if (folder / "complete").is_file():
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    base = ensure_synthetic(CACHE, "dtu_test", 1, views, *BASE, seed) / "scan1"
    scene, rig = synthetic_scene("dtu_test", seed, 0, views, *BASE)
    scale = width / rig.width
    renderer = Renderer(scene)
    rng = np.random.default_rng(seed)
    for v in range(views):
        cam = read_cam(base / "cams" / f"{v:08d}_cam.txt")
        cam.intrinsic = scale_intrinsics(torch.from_numpy(cam.intrinsic), scale).numpy()
        depth = renderer.depth(cam.extrinsic, cam.intrinsic, height, width)
        error = rng.normal(0, noise, depth.shape)
        outlier = rng.random(depth.shape) < OUTLIERS
        lo, hi = depth[depth > 0].min(), depth.max()
        est = np.where(
            outlier | (background & (depth == 0)), rng.uniform(lo, hi, depth.shape), depth * (1 + error)
        ) * (background | (depth > 0))
        conf = np.clip(1 - np.abs(error) / (3 * noise), 0, 1) * np.where(outlier, 0.01, 1)
        image = cv2.resize(read_image(base / "images" / f"{v:08d}.jpg"), (width, height))
        write_pfm(folder / "depth_est" / f"{v:08d}.pfm", est.astype(np.float32))
        write_pfm(folder / "confidence" / f"{v:08d}.pfm", conf.astype(np.float32))
        write_cam(folder / "cams" / f"{v:08d}_cam.txt", cam)
        write_image(folder / "images" / f"{v:08d}.jpg", image)
    write_pair(folder / "pair.txt", read_pair(base / "pair.txt"))
    (folder / "complete").write_text("")
    return folder


# ------------------------------------------------------------------------------------------------------------
# the reference, loaded from its checkout


def load_script(checkout: Path, script: str, argv: list[str]) -> types.ModuleType:
    """Import ``checkout/script`` as a module, its command line being ``argv`` (module docstring: shims)."""
    path = checkout / script
    if not path.is_file():
        raise SystemExit(f"{path}: not found; --reference must be a checkout of GC-MVSNet")
    if str(checkout) not in sys.path:
        sys.path.insert(0, str(checkout))
    spec = importlib.util.spec_from_file_location(f"reference_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    saved_argv, saved_models = sys.argv, sys.modules.get("models")
    sys.argv = [str(path), *argv]
    sys.modules["models"] = types.ModuleType("models")  # the network: unused by the fusion
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # both print their arguments
            spec.loader.exec_module(module)
    except ModuleNotFoundError as err:
        raise SystemExit(
            f"{path}: cannot import {err.name!r}; install the benchmark extra: pip install -e '.[bench]'"
        ) from None
    finally:
        sys.argv = saved_argv
        if saved_models is None:
            sys.modules.pop("models", None)
        else:
            sys.modules["models"] = saved_models
    return module


def reference_fusions(checkout: Path) -> dict:
    """``{method: fuse(scan_folder, work_dir, ply_path)}`` running the reference's ``filter_depth``."""
    normal = load_script(
        checkout,
        "test.py",
        [
            "--interval_scale",
            "1.06",
            "--conf",
            str(SETTINGS["normal"]["conf"]),
            "--thres_view",
            str(SETTINGS["normal"]["thres_view"]),
        ],
    )
    dynamic = load_script(
        checkout,
        "dynamic_fusion.py",
        ["--test_dataset", "dtu", "--thres_view", str(SETTINGS["dynamic"]["thres_view"])],
    )

    def linked(scan: Path, work: Path) -> str:
        """``work/scan1`` with links to the scan's files: the reference writes its masks there."""
        folder = work / scan.name
        folder.mkdir(exist_ok=True)
        for name in ("cams", "images", "depth_est", "confidence", "pair.txt"):
            if not (folder / name).exists():
                (folder / name).symlink_to(scan / name)
        return str(folder)

    def run_normal(scan: Path, work: Path, ply: Path) -> None:
        folder = linked(scan, work)
        normal.filter_depth(folder, folder, folder, str(ply))

    def run_dynamic(scan: Path, work: Path, ply: Path) -> None:
        folder = linked(scan, work)
        dynamic.filter_depth(
            folder, folder, os.path.join(folder, "pair.txt"), str(ply), SETTINGS["dynamic"]["photo_threshold"]
        )

    return {"normal": run_normal, "dynamic": run_dynamic}


# ------------------------------------------------------------------------------------------------------------


def read_cloud(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``[P, 3]`` float32 points and ``[P, 3]`` uint8 colours of the reference's PLY file."""
    from plyfile import PlyData

    v = PlyData.read(str(path))["vertex"].data
    return (
        np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float32),
        np.stack([v["red"], v["green"], v["blue"]], 1),
    )


def closeness(ours: tuple[np.ndarray, np.ndarray], ref: tuple[np.ndarray, np.ndarray]) -> str:
    """Nearest reference point of a sample of gcmvs points: distance percentiles and equal colours."""
    from scipy.spatial import cKDTree

    pick = np.random.default_rng(0).choice(len(ours[0]), min(SAMPLE, len(ours[0])), replace=False)
    dist, idx = cKDTree(ref[0], balanced_tree=False).query(ours[0][pick], k=1, workers=-1)
    same = (ours[1][pick] == ref[1][idx]).all(axis=1).mean()
    p50, p999 = np.percentile(dist, [50, 99.9])
    return (
        f"nearest reference point of {len(pick):,} gcmvs points: median {p50:.2e}, 99.9 % {p999:.2e} "
        f"scene units, same colour {100 * same:.2f} %"
    )


def bench_method(method: str, folder: Path, dev, work: Path, reference, repeats: int) -> str:
    """One method: gcmvs timed (and the reference, when given one), the result lines."""
    from benchmarks.timing import interleaved_best
    from gcmvs.fusion import fuse_scene

    params = SETTINGS[method]
    ours_ply, ref_ply = work / f"gcmvs_{method}.ply", work / f"reference_{method}.ply"

    last = {}

    def ours() -> None:
        last["cloud"] = fuse_scene(folder, method, dev, progress=False, **params)
        last["cloud"].write(ours_ply)  # on the host: also waits for the device

    def ref() -> None:
        with contextlib.redirect_stdout(io.StringIO()), np.errstate(all="ignore"):  # it prints per view
            reference(folder, work, ref_ply)

    times = interleaved_best(
        {"gcmvs": ours} | ({"reference": ref} if reference else {}), repeats, warmup=False
    )
    ours_cloud = last["cloud"].points, last["cloud"].colours
    line = (
        f"{method:8s} gcmvs     {times['gcmvs'][0]:6.2f} s wall {times['gcmvs'][1]:6.2f} s CPU, "
        f"{len(ours_cloud[0])} points"
    )
    if reference is None:
        return line
    ref_cloud = read_cloud(ref_ply)
    n_ours, n_ref = len(ours_cloud[0]), len(ref_cloud[0])
    (ref_wall, ref_cpu), (wall, cpu) = times["reference"], times["gcmvs"]
    return (
        f"{line}\n         reference {ref_wall:6.2f} s wall {ref_cpu:6.2f} s CPU, {n_ref} points\n"
        f"         speed-up {ref_wall / wall:.1f}x wall, {ref_cpu / cpu:.1f}x CPU; points "
        f"{n_ours - n_ref:+d} ({100 * (n_ours - n_ref) / max(n_ref, 1):+.4f} %)\n         "
        f"{closeness(ours_cloud, ref_cloud)}"
    )


def run_reference(checkout: Path, method: str, folder: Path, ply: Path) -> None:
    """``--run-reference``: the reference's fusion run once, as its own process (``--whole-command``)."""
    fuse = reference_fusions(checkout)[method]
    with tempfile.TemporaryDirectory() as work:
        with contextlib.redirect_stdout(io.StringIO()), np.errstate(all="ignore"):
            fuse(folder, Path(work), ply)


def _command_time(cmd: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds (user + sys of the child) of one command; its output is discarded."""
    before, wall = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - wall
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    return wall, after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime


def whole_commands(folder: Path, checkout: Path | None, work: Path, device: str, repeats: int) -> None:
    """Each method as users run it, a fresh process each time (start-up and imports included), the sides
    taking turns: ``python -m gcmvs.fusion SCAN --method M --out F.ply`` (thresholds as SETTINGS, which are
    its defaults; progress bar on, as by default) against ``--run-reference`` (the reference's
    ``filter_depth`` loaded as in-process, with everything its scripts import). Also timed: the floor of any
    torch program here, ``python -c "import torch"``."""
    py = sys.executable
    floor = [py, "-c", "import torch"]
    for method, params in SETTINGS.items():
        ours = [py, "-m", "gcmvs.fusion", str(folder), "--method", method, "--out", str(work / "g.ply")]
        ours += ["--device", device]
        for key, value in params.items():
            ours += [f"--{key.replace('_', '-')}", str(value)]
        cmds = {"gcmvs": ours, "import torch": floor}
        if checkout is not None:
            cmds["reference"] = [
                py,
                "-m",
                "benchmarks.bench_fusion",
                "--reference",
                str(checkout),
                "--run-reference",
                method,
                "--scan",
                str(folder),
                "--out",
                str(work / "r.ply"),
            ]
        best = {name: (float("inf"), float("inf")) for name in cmds}
        for _ in range(repeats):
            for name, cmd in cmds.items():
                wall, cpu = _command_time(cmd)
                best[name] = (min(best[name][0], wall), min(best[name][1], cpu))
        (wall, cpu), (fwall, fcpu) = best["gcmvs"], best["import torch"]
        line = f"{method:8s} whole command: gcmvs {wall:6.2f} s wall {cpu:6.2f} s CPU"
        if checkout is not None:
            rwall, rcpu = best["reference"]
            line += (
                f" | reference {rwall:6.2f} s wall {rcpu:6.2f} s CPU | speed-up {rwall / wall:.1f}x wall, "
                f"{rcpu / cpu:.1f}x CPU"
            )
        print(
            f"{line}\n         (python -c 'import torch' alone: {fwall:.2f} s wall {fcpu:.2f} s CPU)",
            flush=True,
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", type=Path, help="a GC-MVSNet checkout to time against")
    parser.add_argument("--views", type=int, default=49, help="views of the scan (default: 49)")
    parser.add_argument("--repeats", type=int, default=2, help="timed runs per side (default 2)")
    parser.add_argument("--device", default="cpu", help="gcmvs device (default: cpu)")
    parser.add_argument(
        "--whole-command",
        action="store_true",
        help="also time each side as a command of its own, start-up and imports included",
    )
    parser.add_argument("--run-reference", choices=tuple(SETTINGS), help=argparse.SUPPRESS)
    parser.add_argument("--scan", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.run_reference:  # the reference's side of --whole-command
        run_reference(args.reference.resolve(), args.run_reference, args.scan, args.out)
        return

    import torch

    folder = build_scan(args.views)
    reference = reference_fusions(args.reference.resolve()) if args.reference else {}
    dev = torch.device(args.device)
    print(
        f"scan: {folder.relative_to(CACHE.parents[1])} ({args.views} views, {HEIGHT}x{WIDTH}); gcmvs on "
        f"{dev} with {torch.get_num_threads()} torch threads; min of {args.repeats} runs; load average "
        f"{os.getloadavg()[0]:.1f}"
    )
    if not reference:
        print("no --reference checkout given: timing gcmvs only")
    from gcmvs.fusion import fuse_scene

    fuse_scene(folder, "normal", dev, progress=False, **SETTINGS["normal"])  # warm-up
    with tempfile.TemporaryDirectory() as tmp:
        for method in SETTINGS:
            line = bench_method(method, folder, dev, Path(tmp), reference.get(method), args.repeats)
            print(line, flush=True)
        if args.whole_command:
            checkout = args.reference.resolve() if args.reference else None
            whole_commands(folder, checkout, Path(tmp), args.device, args.repeats)
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
