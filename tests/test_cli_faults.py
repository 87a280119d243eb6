"""Every command line answers a missing file, a truncated file, NaN values and a wrong layout with exit status
1 and one error line naming the offending file, no traceback — through the real commands in subprocesses
(``gcmvs.test``, ``gcmvs.fusion``, ``gcmvs.evaluate dtu|blendedmvs|tnt``, ``gcmvs.experiments run|collect``).

Each case copies tiny synthetic inputs in the real layouts, breaks one file, and runs the command; the cases
run two at a time (each is mostly interpreter start-up)."""

from __future__ import annotations

import json
import shutil
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from cli_inputs import blendedmvs_set, perfect_recon, run_module, tnt_set, truncate
from gcmvs.data.io import read_pfm, write_pfm
from gcmvs.fusion.ply import write_ply

pytestmark = pytest.mark.slow

FAULTS = ("missing", "truncated", "nan", "layout")
TEST_ARGS = [
    "scenes.scenes=[scan1]",
    "scenes.num_views=2",
    "scenes.max_size=[64,96]",
    "cascade.ndepths=[8,8,8]",
    "num_workers=0",
    "device=cpu",
]


def _nan_cam(path: Path) -> None:
    """The camera's depth line with a NaN depth_min."""
    lines = path.read_text().rstrip("\n").split("\n")
    lines[-1] = " ".join(["nan", *lines[-1].split()[1:]])
    path.write_text("\n".join(lines) + "\n")


def _nan_pfm(path: Path) -> None:
    values = read_pfm(path).copy()
    values[3, 5] = np.nan
    write_pfm(path, values)


def _colour_pfm(path: Path) -> None:
    """A 3-channel PF file where a single-channel map belongs."""
    values = read_pfm(path)
    write_pfm(path, np.repeat(values[..., None], 3, axis=2))


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


# --- one builder per command: (work folder, inputs, fault) -> (module, arguments, the file to be named)
def _test(work: Path, inp: dict, fault: str):
    root, ckpt = _copy(inp["scan"], work / "scans"), inp["weights"]
    cam = root / "scan1" / "cams" / "00000001_cam.txt"
    named = cam
    if fault == "missing":
        cam.unlink()
    elif fault == "truncated":
        ckpt = work / "weights.ckpt"
        ckpt.write_bytes(inp["weights"].read_bytes())
        truncate(ckpt)
        named = ckpt
    elif fault == "nan":
        _nan_cam(cam)
    elif fault == "layout":
        (root / "scan1" / "images").rename(root / "scan1" / "imgs")
        named = root / "scan1"
    return (
        "gcmvs.test",
        [f"scenes.root={root}", f"ckpt_path={ckpt}", f"out_dir={work / 'out'}", *TEST_ARGS],
        named,
    )


def _fusion(work: Path, inp: dict, fault: str):
    scene = _copy(inp["scan"] / "scan1", work / "scan1")
    named = scene / ("confidence" if fault == "nan" else "depth_est") / "00000001.pfm"
    {"missing": Path.unlink, "truncated": truncate, "nan": _nan_pfm, "layout": _colour_pfm}[fault](named)
    return (
        "gcmvs.fusion",
        [str(scene), "--out", str(work / "cloud.ply"), "--device", "cpu", "--quiet", "--thres-view", "1"],
        named,
    )


def _dtu(work: Path, inp: dict, fault: str):
    gt, recon = work / "gt", _copy(inp["recon"], work / "recon")
    for part in ("Points", "ObsMask"):
        shutil.copytree(inp["scan"] / part, gt / part)
    if fault == "missing":
        named = gt / "ObsMask" / "Plane1.mat"
        named.unlink()
    elif fault == "truncated":  # an interrupted copy of a binary PLY; a small one: open3d reads the missing
        named = recon / "mvsnet001_l3.ply"  # vertices as zeros, and too many coincident points exhaust memory
        points = np.loadtxt(inp["recon_xyz"])[:2000]
        write_ply(named, points, np.zeros(points.shape, np.uint8))
        truncate(named, 0.6)
    elif fault == "nan":
        named = gt / "Points" / "stl" / "stl001_total.ply"
        points = np.loadtxt(inp["recon_xyz"])
        points[7] = np.nan
        write_ply(named, points, np.zeros(points.shape, np.uint8))
    else:
        named = gt / "ObsMask" / "ObsMask1_10.mat"
        mat = scipy.io.loadmat(named)
        scipy.io.savemat(named, {"ObsMask": mat["ObsMask"][:, :, 0], "BB": mat["BB"], "Res": mat["Res"]})
    return "gcmvs.evaluate", ["dtu", "--recon", str(recon), "--gt", str(gt), "--out", str(work / "s")], named


def _blendedmvs(work: Path, inp: dict, fault: str):
    root, pred = _copy(inp["bld"], work / "bld"), _copy(inp["pred"], work / "pred")
    scene = (root / "validation_list.txt").read_text().split()[0]
    named = pred / scene / "depth_est" / "00000001.pfm"
    if fault == "missing":
        named = root / scene / "rendered_depth_maps" / "00000001.pfm"
        named.unlink()
    else:
        {"truncated": truncate, "nan": _nan_pfm, "layout": _colour_pfm}[fault](named)
    return (
        "gcmvs.evaluate",
        ["blendedmvs", "--pred", str(pred), "--root", str(root), "--out", str(work / "s")],
        named,
    )


def _tnt(work: Path, inp: dict, fault: str):
    gt, recon = _copy(inp["tnt_gt"], work / "gt"), _copy(inp["tnt_recon"], work / "recon")
    named = gt / "Barn" / "Barn_trans.txt"
    if fault == "missing":
        named.unlink()
    elif fault == "truncated":
        named = recon / "Barn.ply"
        truncate(named, 0.6)
    elif fault == "nan":
        named.write_text("1 0 0 0\n0 nan 0 0\n0 0 1 0\n0 0 0 1\n")
    else:
        named = gt / "Barn" / "Barn.json"
        named.write_text(json.dumps({"class_name": "SelectionPolygonVolume", "orthogonal_axis": "Z"}))
    return "gcmvs.evaluate", ["tnt", "--recon", str(recon), "--gt", str(gt), "--out", str(work / "s")], named


def _run(work: Path, inp: dict, fault: str):
    # the test scenes of gcmvs.test broken, but the missing file is the checkpoint of a test-time table
    module, test_args, named = _test(work, inp, "checkpoint" if fault == "missing" else fault)
    args = dict(a.split("=", 1) for a in test_args)
    if fault == "missing":
        named = args["ckpt_path"] = str(work / "none.ckpt")
    tests = ",".join(f"'{a}'" for a in TEST_ARGS)
    return (
        "gcmvs.experiments",
        [
            "run",
            "table1",
            "--dir",
            str(work / "runs"),
            f"protocol.scenes_root={args['scenes.root']}",
            f"protocol.gt_root={args['scenes.root']}",
            f"protocol.ckpt_path={args['ckpt_path']}",
            f"protocol.test_overrides=[{tests}]",
            "++protocol.fusion.thres_view=0",
            "++protocol.fusion.conf=0.0",
        ],
        named,
    )


def _collect(work: Path, inp: dict, fault: str):
    sweep = work / "sweep"
    job = sweep / "0"
    (job / ".hydra").mkdir(parents=True)
    (sweep / "multirun.yaml").write_text("{}\n")
    (job / ".hydra" / "overrides.yaml").write_text("- +protocol=dtu\n")
    record = json.dumps(
        {"status": "ok", "metrics": {"acc": 0.3, "comp": 0.3, "overall": 0.3}, "synthetic": False}
    )
    named = job / "eval.json"
    named.write_text(record)
    if fault == "missing":
        named = sweep = work / "nowhere"
    elif fault == "truncated":
        truncate(named)
    elif fault == "nan":
        named.write_text(record.replace('0.3, "comp"', 'NaN, "comp"'))
    else:  # a job folder where a multirun folder belongs
        named = sweep = job
    return "gcmvs.experiments", ["collect", "table1", str(sweep), "--out", str(work / "tables")], named


COMMANDS = {
    "test": _test,
    "fusion": _fusion,
    "evaluate-dtu": _dtu,
    "evaluate-blendedmvs": _blendedmvs,
    "evaluate-tnt": _tnt,
    "experiments-run": _run,
    "experiments-collect": _collect,
}
# experiments run goes through gcmvs.test's readers (the cases above) in a job of its own (two more processes
# per case): two of its faults, one in the checkpoint and one in the scenes, show that the job's error line
# reaches the table's command
RUN_FAULTS = ("missing", "nan")
CASES = [
    (command, fault)
    for command in COMMANDS
    for fault in FAULTS
    if command != "experiments-run" or fault in RUN_FAULTS
]


@pytest.fixture(scope="module")
def results(tmp_path_factory, random_weights, dtu_test_scan) -> dict:
    """``{(command, fault): (completed process, the file it must name)}`` for every case."""
    from gcmvs.evaluation.dtu import read_points

    base = tmp_path_factory.mktemp("inputs")
    inp = {"scan": dtu_test_scan, "weights": random_weights}
    inp["recon"] = perfect_recon(inp["scan"], base / "recon")
    np.savetxt(base / "stl.xyz", read_points(inp["scan"] / "Points" / "stl" / "stl001_total.ply"))
    inp["recon_xyz"] = base / "stl.xyz"
    inp["bld"], inp["pred"] = blendedmvs_set(base)
    inp["tnt_gt"], inp["tnt_recon"] = tnt_set(base / "tnt")
    cases = {}
    for command, fault in CASES:
        work = base / f"{command}-{fault}"
        work.mkdir()
        cases[command, fault] = (work, *COMMANDS[command](work, inp, fault))

    def run(case):
        work, module, args, named = cases[case]
        return case, (run_module(module, args, work, timeout=600), named)

    with ThreadPoolExecutor(2) as pool:
        return dict(pool.map(run, cases))


@pytest.mark.parametrize(("command", "fault"), CASES, ids=[f"{c}-{f}" for c, f in CASES])
def test_bad_input_is_one_line_naming_the_file(results, command, fault):
    proc, named = results[command, fault]
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    shown = f"stdout:\n{proc.stdout[-1500:]}\nstderr:\n{proc.stderr[-3000:]}"
    assert proc.returncode == 1, shown
    assert "Traceback" not in proc.stderr + proc.stdout, shown
    assert len(errors) == 1 and str(named) in errors[0], shown
