"""DataModules on tiny synthetic roots: batch shapes, view counts, sharding, seeded and resumable order, the
synthetic cache under concurrency, the shipped configs, and the errors raised before training starts."""

from __future__ import annotations

import inspect
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import lightning as L
import pytest
import torch
from hydra.utils import get_class, instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from omegaconf import OmegaConf

from gcmvs.data import (
    STAGES,
    BlendedMVSDataModule,
    DatasetLayoutError,
    DTUDataModule,
    MVSFormatError,
    SyntheticBlendedMVSDataModule,
    SyntheticDTUDataModule,
    ensure_synthetic,
    prepare_synthetic,
    synthetic_name,
)
from gcmvs.data import cache as cache_module
from gcmvs.data.sampling import ResumableDataLoader, ShardedSampler, seed_worker
from gcmvs.data.synthetic import GENERATOR_VERSION, generate

CONF = Path(__file__).resolve().parents[1] / "conf" / "data"
H, W, VIEWS = 64, 80, 9  # 9 views: every reference lists 8 sources, enough for N = 5, M = 8
LOADER = {"num_workers": 0, "persistent_workers": False}


@pytest.fixture(scope="module")
def dtu_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("dtu")
    generate("dtu", root, scenes=3, views=VIEWS, height=H, width=W, seed=0, progress=False)
    return root


@pytest.fixture(scope="module")
def bld_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bld")
    generate("blendedmvs", root, scenes=2, views=8, height=H, width=W, seed=0, progress=False)
    return root


def dtu(root: Path, **kwargs) -> DTUDataModule:
    args = {
        "train_scans": [1, 2],
        "val_scans": [3],
        "num_views_net": 3,
        "num_gc_views": 4,
        "lights": [0, 3],
        "val_lights": [3],
        "batch_size": 2,
        **LOADER,
        **kwargs,
    }
    return DTUDataModule(root, **args)


def fake_trainer(
    rank: int = 0,
    world: int = 1,
    epoch: int = 0,
    processed: int = 0,
    per_epoch: int = 1,
    distributed_sampler: bool = False,
) -> SimpleNamespace:
    """The attributes of a Trainer the DataModules read (rank, world, progress counters)."""
    progress = SimpleNamespace(current=SimpleNamespace(processed=processed))
    return SimpleNamespace(
        global_rank=rank,
        world_size=world,
        current_epoch=epoch,
        num_training_batches=per_epoch,
        fit_loop=SimpleNamespace(epoch_loop=SimpleNamespace(batch_progress=progress)),
        _accelerator_connector=SimpleNamespace(
            use_distributed_sampler=distributed_sampler, is_distributed=world > 1
        ),
    )


def sample_ids(loader, dataset) -> list[tuple]:
    """(scan, ref, light) of every sample the loader's sampler yields, in order, without loading them."""
    return [dataset.samples[i][:2] + dataset.samples[i][3:] for i in loader.sampler]


def batch_ids(batch: dict) -> list[tuple]:
    return list(zip(batch["scan"], batch["ref_view"].tolist(), batch["light"].tolist(), strict=True))


# --- batches and views
def test_dtu_batches_and_view_counts(dtu_root):
    dm = dtu(dtu_root)
    assert dm.train_dataset is None and dm.val_dataset is None  # nothing built before setup
    assert (dm.metrics, dm.num_views_net, dm.num_gc_views, dm.num_views, dm.val_num_views_net) == (
        "dtu",
        3,
        4,
        5,
        5,
    )
    dm.setup("fit")
    assert len(dm.train_dataset) == 2 * VIEWS * 2 and len(dm.val_dataset) == VIEWS
    batch = next(iter(dm.train_dataloader()))
    assert set(batch) >= {
        "imgs",
        "intrinsics",
        "extrinsics",
        "depth_values",
        "depth_interval",
        "depth",
        "mask",
        "src_depths",
        "view_ids",
        "scan",
        "ref_view",
        "light",
    }
    assert batch["imgs"].shape == (2, 3, 3, H, W)  # [B, N, 3, H, W]
    assert batch["intrinsics"].shape == (2, 5, 3, 3) and batch["extrinsics"].shape == (2, 5, 4, 4)
    assert batch["view_ids"].shape == (2, 5) and batch["depth_values"].shape == (2, 192)
    for stage, k in zip(STAGES, (4, 2, 1), strict=True):
        assert batch["src_depths"][stage].shape == (2, 4, H // k, W // k)  # [B, M, h, w]
        assert batch["depth"][stage].shape == (2, H // k, W // k) and batch["mask"][stage].dtype == torch.bool
    assert set(batch["light"].tolist()) <= {0, 3} and set(batch["scan"]) <= {"scan1", "scan2"}

    val = next(iter(dm.val_dataloader()))
    assert val["imgs"].shape == (2, 5, 3, H, W)  # "all": the network sees all V = 1 + max(N-1, M) views
    assert val["src_depths"]["stage1"].shape == (2, 4, H // 4, W // 4)
    assert val["light"].tolist() == [3, 3] and val["scan"] == ["scan3", "scan3"]

    net = dtu(dtu_root, val_views="net", num_views_net=5, num_gc_views=2)
    net.setup("validate")
    assert net.train_dataset is None
    val = next(iter(net.val_dataloader()))
    assert val["imgs"].shape == (2, 5, 3, H, W) and val["intrinsics"].shape == (2, 5, 3, 3)
    assert val["src_depths"]["stage3"].shape == (2, 2, H, W)


def test_lights_and_per_device_batch_size(dtu_root):
    dm = dtu(dtu_root, lights=[1, 4, 6], val_lights=[0, 2], batch_size=5, val_batch_size=4)
    dm.setup("fit")
    assert {s[3] for s in dm.train_dataset.samples} == {1, 4, 6}
    assert {s[3] for s in dm.val_dataset.samples} == {0, 2}
    train = dm.train_dataloader()
    assert len(dm.train_dataset) == 54 and len(train) == 54 // 5  # drop_last
    assert [len(b) for b in train.batch_sampler] == [5] * 10
    val = dm.val_dataloader()
    assert [len(b) for b in val.batch_sampler] == [4, 4, 4, 4, 2]  # 18 samples, nothing dropped
    dm.trainer = fake_trainer(rank=1, world=2)  # batch_size is per device: 27 samples on this rank
    assert [len(b) for b in dm.train_dataloader().batch_sampler] == [5] * 5
    assert [len(b) for b in dm.val_dataloader().batch_sampler] == [4, 4, 1]


def test_loader_settings(dtu_root):
    dm = dtu(dtu_root)
    dm.setup("fit")
    train, val = dm.train_dataloader(), dm.val_dataloader()
    assert isinstance(train, ResumableDataLoader) and isinstance(train.sampler, ShardedSampler)
    assert train.drop_last and train.worker_init_fn is seed_worker and val.worker_init_fn is seed_worker
    assert (train.sampler.shuffle, train.sampler.drop_last, val.sampler.shuffle, val.sampler.drop_last) == (
        True,
        True,
        False,
        False,
    )
    assert train.pin_memory == torch.cuda.is_available() and not train.persistent_workers  # auto; 0 workers
    unpinned = dtu(dtu_root, pin_memory=False)
    unpinned.setup("fit")
    assert unpinned.train_dataloader().pin_memory is False and unpinned.val_dataloader().pin_memory is False
    workers = dtu(dtu_root, num_workers=1, persistent_workers=True)  # the same batches from a worker
    workers.setup("fit")
    loader = workers.train_dataloader()
    assert loader.persistent_workers and loader.num_workers == 1
    in_worker, in_main = next(iter(loader)), next(iter(train))
    assert batch_ids(in_worker) == batch_ids(in_main) and torch.equal(in_worker["imgs"], in_main["imgs"])
    seeds = {}
    for seed in (0, 1):
        for rank in (0, 1):
            other = dtu(dtu_root, seed=seed)
            other.trainer = fake_trainer(rank=rank, world=2)
            other.setup("fit")
            seeds[seed, rank] = other.train_dataloader().generator.initial_seed()
    assert len(set(seeds.values())) == 4  # seeded from (seed, rank)
    again = dtu(dtu_root, seed=1)
    again.trainer = fake_trainer(rank=1, world=2)
    again.setup("fit")
    assert again.train_dataloader().generator.initial_seed() == seeds[1, 1]


# --- sharding, order, resume
def test_two_ranks_shard_train_and_val(dtu_root):
    shards = {}
    for rank in (0, 1):
        dm = dtu(dtu_root, train_scans=[1], lights=[3], batch_size=1)  # 9 training and 9 validation samples
        dm.trainer = fake_trainer(rank=rank, world=2)
        dm.setup("fit")
        shards[rank] = (
            sample_ids(dm.train_dataloader(), dm.train_dataset),
            sample_ids(dm.val_dataloader(), dm.val_dataset),
        )
    (train0, val0), (train1, val1) = shards[0], shards[1]
    assert len(train0) == len(train1) == 4 and not set(train0) & set(train1)  # equal lengths, tail dropped
    assert len(set(train0 + train1)) == 8
    assert (len(val0), len(val1)) == (5, 4) and not set(val0) & set(val1)
    assert sorted(val0 + val1) == sorted(s[:2] + s[3:] for s in dm.val_dataset.samples)  # union = all, once
    # what the loader delivers is what the sampler says
    dm = dtu(dtu_root, train_scans=[1], lights=[3], batch_size=1)
    dm.trainer = fake_trainer(rank=1, world=2)
    dm.setup("validate")
    assert [batch_ids(b)[0] for b in dm.val_dataloader()] == val1


def test_epoch_and_seed_fix_the_order(dtu_root):
    def order(seed: int, epoch: int) -> list[tuple]:
        dm = dtu(dtu_root, seed=seed)
        dm.setup("fit")
        loader = dm.train_dataloader()
        loader.sampler.set_epoch(epoch)
        return sample_ids(loader, dm.train_dataset)

    first = order(0, 0)
    assert len(first) == 36 and sorted(first) == sorted(set(first))
    assert order(0, 0) == first  # two fresh DataModules, same seed: same order
    assert order(0, 1) != first and sorted(order(0, 1)) == sorted(first)  # set_epoch reshuffles
    assert order(1, 0) != first
    dm = dtu(dtu_root)
    dm.setup("fit")
    loader = dm.train_dataloader()
    assert batch_ids(next(iter(loader))) == first[:2]  # the batches follow the sampler


def test_resumable_loader_round_trip(dtu_root):
    dm = dtu(dtu_root, seed=3)
    dm.setup("fit")
    loader = dm.train_dataloader()
    per_epoch = len(loader)
    assert per_epoch == 18
    loader.sampler.set_epoch(1)
    epoch1 = [b for b in loader.batch_sampler]
    assert loader.state_dict()["batches"] == 0  # no trainer: nothing trained yet in the sampler's epoch
    dm.trainer = fake_trainer(epoch=1, processed=5, per_epoch=per_epoch)  # 5 batches of epoch 1 trained
    state = loader.state_dict()
    assert (state["epoch"], state["batches"], state["seed"], state["world_size"], state["batch_size"]) == (
        1,
        5,
        3,
        1,
        2,
    )
    dm.trainer = fake_trainer(epoch=1, processed=per_epoch, per_epoch=per_epoch)
    assert (loader.state_dict()["epoch"], loader.state_dict()["batches"]) == (2, 0)  # at the epoch's end

    fresh = dtu(dtu_root, seed=3)
    fresh.setup("fit")
    resumed = fresh.train_dataloader()
    resumed.load_state_dict(state)
    resumed.sampler.set_epoch(1)  # what the Trainer does before iterating
    batches = list(iter(resumed))
    samples = fresh.train_dataset.samples
    expected = [[samples[i][:2] + samples[i][3:] for i in b] for b in epoch1[5:]]
    assert [batch_ids(b) for b in batches] == expected
    resumed.sampler.set_epoch(2)
    assert len(list(resumed.batch_sampler)) == per_epoch  # the next epoch is whole again
    wrong = dtu(dtu_root, seed=4)
    wrong.setup("fit")
    with pytest.raises(ValueError, match="written with seed 3"):
        wrong.train_dataloader().load_state_dict(state)


class _Probe(L.LightningModule):
    """Records the (scan, ref, light) of every training batch."""

    def __init__(self) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.ones(()))
        self.seen: list[list[tuple]] = []

    def training_step(self, batch, batch_idx):
        self.seen.append(batch_ids(batch))
        return (batch["imgs"].mean() * self.weight) ** 2

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def test_lightning_fit_checkpoints_and_resumes_the_data_order(dtu_root, tmp_path):
    """A run killed after a periodic checkpoint at step 3 resumes with the batches the full run saw next."""

    def trainer(callbacks=()) -> L.Trainer:
        return L.Trainer(
            accelerator="cpu",
            devices=1,
            max_steps=6,
            limit_val_batches=0,
            logger=False,
            callbacks=list(callbacks),
            enable_checkpointing=bool(callbacks),
            enable_progress_bar=False,
            enable_model_summary=False,
            use_distributed_sampler=False,
            default_root_dir=tmp_path,
        )

    full = _Probe()
    every3 = ModelCheckpoint(dirpath=tmp_path / "ckpt", every_n_train_steps=3, save_top_k=-1)
    trainer([every3]).fit(full, datamodule=dtu(dtu_root, seed=5))
    ckpt = tmp_path / "ckpt" / "epoch=0-step=3.ckpt"
    state = torch.load(ckpt, weights_only=False)["loops"]["fit_loop"]["state_dict"]["combined_loader"]
    assert state == [{"epoch": 0, "batches": 3, "seed": 5, "world_size": 1, "batch_size": 2}]
    resumed = _Probe()
    trainer().fit(resumed, datamodule=dtu(dtu_root, seed=5), ckpt_path=ckpt)
    assert len(full.seen) == 6 and resumed.seen == full.seen[3:]
    assert len({s for b in full.seen for s in b}) == 12  # distinct samples within the epoch


# --- synthetic DataModules and the cache
def test_synthetic_dtu_generates_once_and_loads_like_dtu(tmp_path):
    cache = tmp_path / "cache"
    args = {
        "cache_dir": cache,
        "scenes": 2,
        "views": VIEWS,
        "height": H,
        "width": W,
        "generator_seed": 7,
        "num_views_net": 3,
        "num_gc_views": 8,
        "lights": [2],
        "batch_size": 3,
        **LOADER,
    }
    dm = SyntheticDTUDataModule(**args)
    assert not cache.exists()  # the constructor writes nothing
    assert (dm.train_scans, dm.val_scans, dm.metrics) == (["scan1"], ["scan2"], "dtu")
    assert dm.root == cache / synthetic_name("dtu", 2, VIEWS, H, W, 7)
    dm.prepare_data()
    marker = dm.root / cache_module.MARKER
    assert json.loads(marker.read_text()) == {
        "fmt": "dtu",
        "scenes": 2,
        "views": VIEWS,
        "height": H,
        "width": W,
        "seed": 7,
        "generator_version": GENERATOR_VERSION,
    }
    stamp = marker.stat().st_mtime_ns
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["imgs"].shape == (3, 3, 3, H, W)
    assert batch["src_depths"]["stage2"].shape == (3, 8, H // 2, W // 2)
    assert batch["intrinsics"].shape == (3, 9, 3, 3) and set(batch["light"].tolist()) == {2}
    assert next(iter(dm.val_dataloader()))["imgs"].shape == (3, 9, 3, H, W)
    cropped = SyntheticDTUDataModule(**args, train_crop=[32, 64])
    cropped.setup("fit")  # training windows, whole validation images
    assert next(iter(cropped.train_dataloader()))["src_depths"]["stage1"].shape == (3, 8, 8, 16)
    assert next(iter(cropped.val_dataloader()))["imgs"].shape == (3, 9, 3, H, W)

    other = SyntheticDTUDataModule(**args, val_views="net")
    other.setup("fit")  # no prepare_data: setup ensures the data itself (reused here)
    assert marker.stat().st_mtime_ns == stamp and next(iter(other.val_dataloader()))["imgs"].shape[1] == 3
    plain = DTUDataModule(
        dm.root, [1], [2], num_views_net=3, num_gc_views=8, lights=[2], batch_size=3, **LOADER
    )
    plain.setup("fit")
    assert plain.train_dataset.samples == dm.train_dataset.samples

    fresh = SyntheticDTUDataModule(
        **{
            **args,
            "cache_dir": tmp_path / "other",
            "scenes": 3,
            "train_scans": [1, 3],
            "val_scans": ["scan2"],
        }
    )
    fresh.setup("validate")  # a fresh cache: setup alone generates
    assert fresh.val_scans == ["scan2"] and {s[0] for s in fresh.val_dataset.samples} == {"scan2"}


def test_synthetic_blendedmvs(tmp_path):
    dm = SyntheticBlendedMVSDataModule(
        cache_dir=tmp_path,
        scenes=2,
        views=8,
        height=H,
        width=W,
        num_views_net=3,
        num_gc_views=5,
        batch_size=2,
        **LOADER,
    )
    assert (dm.metrics, dm.num_views, dm.val_num_views_net) == ("blendedmvs", 6, 3)
    dm.prepare_data()
    dm.setup("fit")
    assert len(dm.train_scenes) == 1 and len(dm.val_scenes) == 1
    batch = next(iter(dm.train_dataloader()))
    assert batch["imgs"].shape == (2, 3, 3, H, W) and batch["intrinsics"].shape == (2, 6, 3, 3)
    assert batch["src_depths"]["stage3"].shape == (2, 5, H, W) and batch["depth_values"].shape == (2, 128)
    assert (batch["light"] == -1).all()
    val = next(iter(dm.val_dataloader()))
    assert val["imgs"].shape == (2, 3, 3, H, W) and set(val["scan"]) == set(dm.val_scenes)


def test_blendedmvs_datamodule_on_a_real_layout(bld_root, tmp_path):
    dm = BlendedMVSDataModule(
        bld_root, batch_size=1, num_views_net=4, num_gc_views=3, val_views="all", **LOADER
    )
    dm.setup("fit")
    assert dm.train_scenes == (bld_root / "training_list.txt").read_text().split()
    assert next(iter(dm.val_dataloader()))["imgs"].shape == (1, 4, 3, H, W)  # V = 4 either way
    (tmp_path / "mine.txt").write_text("\n".join(dm.train_scenes + dm.val_scenes))
    both = BlendedMVSDataModule(
        bld_root,
        train_list=tmp_path / "mine.txt",
        val_list="validation_list.txt",
        num_views_net=2,
        num_gc_views=0,
        **LOADER,
    )  # absolute and relative lists
    both.setup("fit")
    assert len(both.train_dataset) == 16 and len(both.train_dataset.samples[0][2]) == 1


_RACER = """
import sys, time
import gcmvs.data.cache as cache
real = cache.generate
def slow(*args, **kwargs):
    print("GENERATING", flush=True)
    time.sleep(1.0)
    return real(*args, **kwargs)
cache.generate = slow
time.sleep(max(0.0, float(sys.argv[2]) - time.time()))
print("PATH", cache.ensure_synthetic(sys.argv[1], "dtu", 1, 3, 64, 80, 0))
"""


def test_concurrent_ensure_synthetic_generates_once(tmp_path):
    cache = tmp_path / "cache"
    start = time.time() + 3.0
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _RACER, str(cache), str(start)],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in outs]
    paths = {line.split(" ", 1)[1] for out, _ in outs for line in out.splitlines() if line.startswith("PATH")}
    assert paths == {str(cache / synthetic_name("dtu", 1, 3, 64, 80, 0))}
    assert sum(out.count("GENERATING") for out, _ in outs) == 1  # the other one waited and reused it
    folder = Path(paths.pop())
    assert (folder / cache_module.MARKER).is_file() and (folder / "Cameras" / "pair.txt").is_file()
    assert sorted(p.name for p in cache.iterdir()) == sorted([folder.name, f".{folder.name}.lock"])


def test_cache_cleans_up_and_separates_settings(tmp_path, monkeypatch):
    name = synthetic_name("dtu", 1, 3, 64, 80, 0)
    stale = tmp_path / f".{name}.partial-4242-deadbeef"
    (stale / "Rectified").mkdir(parents=True)  # left by a killed process
    folder = ensure_synthetic(tmp_path, "dtu", 1, 3, 64, 80, 0)
    assert not stale.exists() and (folder / cache_module.MARKER).is_file()
    stale.mkdir()
    assert ensure_synthetic(tmp_path, "dtu", 1, 3, 64, 80, 0) == folder and not stale.exists()  # complete too

    calls = []
    monkeypatch.setattr(cache_module, "generate", lambda *a, **k: calls.append(k) or generate(*a, **k))
    assert ensure_synthetic(tmp_path, "dtu", 1, 3, 64, 80, 0) == folder and calls == []  # reused
    other = ensure_synthetic(tmp_path, "dtu", 1, 3, 64, 80, 1)  # another seed: another folder
    assert other != folder and len(calls) == 1 and (folder / cache_module.MARKER).is_file()
    assert json.loads((other / cache_module.MARKER).read_text())["seed"] == 1

    (other / cache_module.MARKER).unlink()  # incomplete: regenerated in place
    assert ensure_synthetic(tmp_path, "dtu", 1, 3, 64, 80, 1) == other and len(calls) == 2
    assert (other / cache_module.MARKER).is_file()

    # named datasets (the demo's), with the demo's marker format: reused as they are
    demo = tmp_path / "demo" / "dtu_train"
    demo.mkdir(parents=True)
    spec = {"fmt": "dtu", "scenes": 1, "views": 3, "height": 64, "width": 80}
    (demo / ".complete").write_text(json.dumps({**spec, "seed": 0, "generator_version": GENERATOR_VERSION}))
    assert prepare_synthetic(tmp_path / "demo", {"dtu_train": spec}) == {"dtu_train": demo}
    assert len(calls) == 2
    with pytest.raises(ValueError, match="unknown synthetic format 'dtux'"):
        ensure_synthetic(tmp_path, "dtux", 1, 3, 64, 80, 0)


# --- configs
def _params(cls) -> set[str]:
    """Constructor arguments, following **kwargs to the parent classes."""
    names = set()
    for klass in cls.__mro__:
        if "__init__" not in vars(klass):
            continue
        params = inspect.signature(klass.__init__).parameters
        names |= {n for n, p in params.items() if n != "self" and p.kind is not p.VAR_KEYWORD}
        if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
            return names
    raise AssertionError(f"{cls}: **kwargs reach no concrete constructor")


@pytest.mark.parametrize("name", ["dtu", "blendedmvs", "synthetic", "synthetic_blendedmvs"])
def test_config_keys_are_constructor_arguments(name, tmp_path):
    data = OmegaConf.load(CONF / f"{name}.yaml")
    cfg = OmegaConf.create({"paths": {"cache_dir": str(tmp_path)}, "gc": {"num_gc_views": 6}, "data": data})
    cls = get_class(cfg.data._target_)
    keys = set(cfg.data) - {"_target_"}
    assert keys <= _params(cls), keys - _params(cls)
    if cls in (DTUDataModule, BlendedMVSDataModule):
        assert "root" in keys and cfg.data.root is None
        with pytest.raises(Exception) as err:  # Hydra wraps it, keeping the message
            instantiate(cfg.data)
        assert isinstance(err.value.__cause__ or err.value, DatasetLayoutError)
        assert "data.root: not set" in str(err.value)
    else:
        assert cfg.data.num_gc_views == 6 and cfg.data.cache_dir == str(tmp_path)
        dm = instantiate(cfg.data, scenes=2, views=8, height=H, width=W, num_views_net=3)
        assert type(dm) is cls and dm.num_gc_views == 6 and dm.root.parent == tmp_path
        assert not any(tmp_path.iterdir())  # generation waits for prepare_data / setup


def test_dtu_config_ships_the_reference_splits(dtu_root):
    cfg = OmegaConf.load(CONF / "dtu.yaml")
    train, val = (list(cfg[k]) for k in ("train_scans", "val_scans"))
    # the test split is the gcmvs.test preset's (the DTU test layout, not under data.root)
    preset = OmegaConf.load(CONF.parent / "scenes" / "dtu_test.yaml")
    test = [int(s.removeprefix("scan")) for s in preset.scenes.scenes]
    assert (len(train), len(val), len(test)) == (79, 18, 22)
    assert len(set(train) | set(val) | set(test)) == 119 and train[:3] == [2, 6, 7] and test[-1] == 118
    args = {**OmegaConf.to_container(cfg), "root": str(dtu_root), "num_gc_views": 8, **LOADER}
    del args["_target_"]
    with pytest.raises(DatasetLayoutError) as err:
        DTUDataModule(**args)  # the tiny root has scans 1-3: the reference list names scan6 first as missing
    assert "data.train_scans: scan6 is listed" in str(err.value) and "78 of 79" in str(err.value)
    dm = DTUDataModule(**{**args, "train_scans": [2], "val_scans": [3]})
    assert dm.val_views == "all" and dm.num_views_net == 5


# --- errors before training
@pytest.mark.parametrize("root", [None, "???", ""])
def test_unset_root(root):
    with pytest.raises(DatasetLayoutError) as err:
        DTUDataModule(root, [1], [2])
    message = str(err.value)
    for part in (
        "data.root: not set",
        "Cameras/pair.txt",
        "Cameras/train/",
        "Rectified/",
        "Depths_raw/",
        "dtu_training",
        "python -m gcmvs.data.synthetic --format dtu --out DIR",
    ):
        assert part in message, part
    with pytest.raises(DatasetLayoutError) as err:
        BlendedMVSDataModule(root)
    for part in (
        "data.root: not set",
        "{scene}/blended_images/",
        "{scene}/cams/",
        "{scene}/rendered_depth_maps/",
        "data.train_list",
        "python -m gcmvs.data.synthetic --format blendedmvs --out DIR",
    ):
        assert part in str(err.value), part


def test_bad_roots(tmp_path, dtu_root):
    cases = [
        (tmp_path / "nowhere", "no such folder"),
        (tmp_path / "file.txt", "not a folder"),
        (
            tmp_path / "empty",
            "not the DTU training layout, missing Cameras/pair.txt, Cameras/train/, Rectified/, Depths_raw/",
        ),
    ]
    (tmp_path / "file.txt").write_text("x")
    (tmp_path / "empty").mkdir()
    for root, problem in cases:
        with pytest.raises(DatasetLayoutError) as err:
            DTUDataModule(root, [1], [2])
        assert f"data.root={root}: {problem}" in str(err.value)
        assert "Cameras/pair.txt, Cameras/train/, Rectified/ and Depths_raw/" in str(err.value)
        assert "--format dtu --out DIR" in str(err.value) and err.value.key == "data.root"
    for root, problem in cases[:2]:
        with pytest.raises(DatasetLayoutError, match=f"data.root={root}: {problem}"):
            BlendedMVSDataModule(root)
    with pytest.raises(DatasetLayoutError) as err:
        BlendedMVSDataModule(dtu_root)  # a DTU folder is not a BlendedMVS one
    assert f"data.train_list={dtu_root / 'training_list.txt'}: list file" in str(err.value)
    assert "not found" in str(err.value)


def test_missing_scans_and_scenes(dtu_root, bld_root, tmp_path):
    with pytest.raises(DatasetLayoutError) as err:
        DTUDataModule(dtu_root, [1, 7, "scan8"], [2])
    message = str(err.value)
    assert message.startswith("data.train_scans: scan7 is listed but ")
    assert str(dtu_root / "Rectified" / "scan7_train") in message and "2 of 3 listed scans" in message
    assert "scan7, scan8" in message and "Rectified/scanN_train/ and Depths_raw/scanN/" in message
    with pytest.raises(DatasetLayoutError, match=r"data.val_scans: scan9 is listed but .*scan9_train"):
        DTUDataModule(dtu_root, [1], [9])

    (tmp_path / "list.txt").write_text("nosuchscene\n")
    with pytest.raises(DatasetLayoutError) as err:
        BlendedMVSDataModule(bld_root, val_list=tmp_path / "list.txt")
    assert f"data.val_list={tmp_path / 'list.txt'}: scene nosuchscene is listed but" in str(err.value)
    assert str(bld_root / "nosuchscene" / "blended_images") in str(err.value)
    (tmp_path / "list.txt").write_text("\n")
    with pytest.raises(DatasetLayoutError, match="list file names no scene"):
        BlendedMVSDataModule(bld_root, train_list=tmp_path / "list.txt")


def test_malformed_files_fail_at_setup(tmp_path):
    root = tmp_path / "dtu"
    generate("dtu", root, scenes=1, views=5, height=H, width=W, seed=0, progress=False)
    cam = root / "Cameras" / "train" / "00000003_cam.txt"
    cam.write_text(cam.read_text().replace("intrinsic", "intrinsics"))
    dm = DTUDataModule(root, [1], [1], num_views_net=2, num_gc_views=2, **LOADER)  # the layout is fine
    with pytest.raises(MVSFormatError, match=r"00000003_cam\.txt, line \d+: expected 'intrinsic'"):
        dm.setup("fit")
    (root / "Cameras" / "pair.txt").write_text("5\n0\n2 1 0.5\n")
    with pytest.raises(MVSFormatError, match=r"pair\.txt, line 3: view 0: count says 2 sources"):
        DTUDataModule(root, [1], [1], **LOADER).setup("validate")


def test_bad_arguments(dtu_root, tmp_path):
    cases = [
        ({"val_views": "some"}, "data.val_views must be one of 'all', 'net'"),
        ({"batch_size": 0}, "data.batch_size must be an integer >= 1"),
        ({"num_views_net": 1}, "data.num_views_net must be an integer >= 2"),
        ({"num_workers": -1}, "data.num_workers"),
        ({"seed": -3}, "data.seed"),
        ({"lights": [0, 0]}, "data.lights lists a light more than once"),
        ({"train_scans": ["x"]}, "data.train_scans: 'x' is not a DTU scan"),
        ({"val_scans": []}, "data.val_scans must not be empty"),
        ({"pin_memory": "yes"}, "data.pin_memory must be true, false or null"),
        ({"interval_scale": 0}, "data.interval_scale must be a number > 0"),
        ({"train_crop": [64, 90]}, r"data.train_crop must be null or \[height, width\], multiples of 32"),
        ({"train_crop": [64]}, r"data.train_crop must be null or \[height, width\]"),
    ]
    for kwargs, message in cases:
        with pytest.raises(ValueError, match=message):
            dtu(dtu_root, **kwargs)
    synthetic = {"cache_dir": tmp_path, "height": H, "width": W}
    for kwargs, message in [
        (
            {"views": 8},
            r"data.views=8: the generated pair files list 7 sources per view, "
            r"fewer than the 8 needed",
        ),
        ({"train_scans": [1, 4]}, r"data.train_scans: \['scan4'\] not among the generated"),
        ({"width": 96}, "data.height, data.width: DTU layouts need"),
        ({"cache_dir": None}, "data.cache_dir must be set"),
        ({"train_crop": [64, 2 * W]}, r"data.train_crop \[64, 160\] is larger than the 64x80 images"),
    ]:
        with pytest.raises(ValueError, match=message):
            SyntheticDTUDataModule(**{**synthetic, **kwargs})
    with pytest.raises(ValueError, match="validation_list.txt needs at least 2 scenes"):
        SyntheticBlendedMVSDataModule(tmp_path, scenes=1, views=8, num_views_net=3, num_gc_views=2)
    with pytest.raises(TypeError, match="root"):
        SyntheticDTUDataModule(tmp_path, root=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_loader_misuse(dtu_root):
    dm = dtu(dtu_root, batch_size=19, train_scans=[1], lights=[0, 3])
    with pytest.raises(RuntimeError, match=r"call setup\('fit'\) before the train dataloader"):
        dm.train_dataloader()
    dm.setup("fit")
    with pytest.raises(ValueError, match="18 training samples over 1 process.* than data.batch_size=19"):
        dm.train_dataloader()
    dm.trainer = fake_trainer(rank=0, world=2, distributed_sampler=True)
    with pytest.raises(RuntimeError, match="use_distributed_sampler=False"):
        dm.val_dataloader()
    assert os.fspath(dm.root) == os.fspath(dtu_root)
