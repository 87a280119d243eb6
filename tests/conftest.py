"""Shared fixtures of the platform tests: synthetic roots in the real layouts, and two ways to run training —
in this process (composed exactly as ``python -m gcmvs.train`` composes) and through the real command line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

CONF = Path(__file__).resolve().parents[1] / "conf"
REPO = CONF.parent

if os.environ.get("PYTEST_XDIST_WORKER"):  # `make test` runs one worker a core: one thread each, not a core
    os.environ["OMP_NUM_THREADS"] = "1"  # each, and the same for the commands they start
    os.environ["MKL_NUM_THREADS"] = "1"


def pytest_configure(config) -> None:
    if os.environ.get("PYTEST_XDIST_WORKER"):
        import torch

        torch.set_num_threads(1)


def pytest_collection_modifyitems(session, config, items) -> None:
    """The files with slow tests first (each file kept whole, in its order): the workers take files in this
    order, so that the long ones do not start last."""
    slow = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow)


@pytest.fixture(scope="session")
def synthetic_roots(tmp_path_factory) -> dict[str, Path]:
    """A DTU training root (3 scans x 16 views) and a BlendedMVS root (2 scenes x 16 views), 128 x 160."""
    from gcmvs.data.synthetic import generate

    base = tmp_path_factory.mktemp("roots")
    generate("dtu", base / "dtu", scenes=3, views=16, height=128, width=160, seed=0, progress=False)
    generate(
        "blendedmvs", base / "blendedmvs", scenes=2, views=16, height=128, width=160, seed=0, progress=False
    )
    return {"dtu": base / "dtu", "blendedmvs": base / "blendedmvs"}


@pytest.fixture(scope="session")
def synthetic_cache(tmp_path_factory) -> Path:
    """One cache folder for every test run that uses data=synthetic (the scans are generated once)."""
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="session")
def random_weights(tmp_path_factory) -> Path:
    """A gcmvs checkpoint of a GC-MVSNet with seeded random weights (the converter's format)."""
    import torch

    from gcmvs.models import GCMVSNet
    from gcmvs.models.reference import save_gcmvs_checkpoint

    path = tmp_path_factory.mktemp("weights") / "gcmvsnet.ckpt"
    torch.manual_seed(0)
    save_gcmvs_checkpoint(GCMVSNet(), path)
    return path


@pytest.fixture(scope="session")
def dtu_test_scan(tmp_path_factory) -> Path:
    """Scan 1 in the DTU test layout (4 views), its evaluation ground truth and true depth maps; read-only:
    the command-line tests of kills and bad input copy what they change (see ``cli_inputs.dtu_scan``)."""
    from cli_inputs import dtu_scan

    return dtu_scan(tmp_path_factory.mktemp("dtu_test_scan"), views=4)


def look_at(centre, target):
    """World -> camera 4x4 of a camera at ``centre`` looking at ``target`` (image y down, world -y up)."""
    import numpy as np

    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross([0.0, -1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    E = np.eye(4)
    E[:3, :3], E[:3, 3] = R, -R @ centre
    return E


def compose_run(overrides: list[str], run_dir: Path, cache: Path | None = None):
    """The config ``python -m gcmvs.train OVERRIDES`` would run with, writing into ``run_dir``."""
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    from gcmvs.config import register_resolvers

    register_resolvers()
    extra = [f"paths.cache_dir={cache}"] if cache else []
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=[*overrides, *extra], return_hydra_config=True)
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(run_dir)
        cfg.hydra.runtime.cwd = str(run_dir.parent)
        cfg.hydra.job.num = 0
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


def run_inprocess(overrides: list[str], run_dir: Path, cache: Path | None = None):
    from gcmvs.train import run

    return run(compose_run(overrides, run_dir, cache))


def run_cli(
    args: list[str], cwd: Path, timeout: float = 900, check: bool = True, env: dict | None = None, **popen
) -> subprocess.CompletedProcess:
    """``python -m gcmvs.train ARGS`` in ``cwd`` (so that logs/ and cache/ land there); ``env`` adds to the
    environment."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "HYDRA_FULL_ERROR": "0", **(env or {})}
    proc = subprocess.run(
        [sys.executable, "-m", "gcmvs.train", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        **popen,
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"gcmvs.train {' '.join(args)} failed ({proc.returncode}):\n"
            f"{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
        )
    return proc


@pytest.fixture(scope="module")
def gt_scan(tmp_path_factory):
    """A synthetic DTU test scan (8 views, 128×160) as a fusion input: ray-cast GT depth, confidence 1."""
    import numpy as np

    from gcmvs.data.io import read_cam, read_image, write_pfm
    from gcmvs.data.synthetic import Renderer, generate, synthetic_scene

    root = tmp_path_factory.mktemp("dtu_test")
    generate("dtu_test", root, scenes=1, views=8, height=128, width=160, seed=0, progress=False)
    scene, rig = synthetic_scene("dtu_test", 0, 0, 8, 128, 160)
    renderer = Renderer(scene)
    folder = root / "scan1"
    for v in range(8):
        cam = read_cam(folder / "cams" / f"{v:08d}_cam.txt")
        np.testing.assert_allclose(cam.intrinsic, rig.intrinsics[v])  # the files are the rendered cameras
        depth = renderer.depth(cam.extrinsic, cam.intrinsic, rig.height, rig.width)
        write_pfm(folder / "depth_est" / f"{v:08d}.pfm", depth)
        write_pfm(folder / "confidence" / f"{v:08d}.pfm", np.ones_like(depth))
    assert read_image(folder / "images" / "00000000.jpg").shape[:2] == (rig.height, rig.width)
    return {"root": root, "folder": folder, "scene": scene}
