"""Sharded, seeded, resumable sampling: what lets a killed run continue with the batches it would have seen.

Lightning saves ``state_dict()`` of every training DataLoader that has one in its checkpoints and calls
``load_state_dict()`` on resume; it also calls ``sampler.set_epoch(epoch)`` before every epoch. A
:class:`ResumableDataLoader` over a :class:`ShardedSampler` uses both: the permutation of epoch e is a pure
function of (seed, e), every rank takes its own slice of it, and a run resumed mid-epoch skips the batches
the checkpoint had already trained on (as counted by the trainer, not by the loader, which prefetches).
"""

from __future__ import annotations

import random
from collections.abc import Callable, Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler

__all__ = ["ResumableDataLoader", "ShardedSampler", "seed_worker"]


class ShardedSampler(Sampler[int]):
    """Indices of one rank for one epoch; the same for any number of DataLoader workers.

    Training (``shuffle=True, drop_last=True``): permutation of ``randperm(n, seed + epoch)``, cut to a
    multiple of ``world_size`` so that every rank runs the same number of steps (DDP), rank r takes
    positions r, r + world, ... Validation (``shuffle=False, drop_last=False``): rank r takes r,
    r + world, ... with no padding, so no sample is counted twice (sum-reduced metrics stay exact).

    Args:
        num_samples: dataset length.
        shuffle: permute per epoch.
        seed: base seed of the permutations.
        rank, world_size: this process's slice.
        drop_last: drop the tail that does not divide by ``world_size``.
    """

    def __init__(
        self,
        num_samples: int,
        shuffle: bool = True,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        drop_last: bool = True,
    ) -> None:
        if not 0 <= rank < world_size:
            raise ValueError(f"ShardedSampler: rank {rank} not in [0, {world_size})")
        self.num_samples = int(num_samples)
        self.shuffle, self.seed, self.rank, self.world_size = shuffle, int(seed), rank, world_size
        self.drop_last = drop_last
        self.epoch = 0
        self._skip = (-1, 0)  # (epoch, indices to skip): the interrupted epoch of a resumed run

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def resume(self, epoch: int, skip: int) -> None:
        """Continue at ``epoch``, ``skip`` indices into its slice.

        The skip holds for every iteration of that epoch until another epoch is iterated: Lightning may
        create the iterator once before and once after ``set_epoch`` (with workers, indices are drawn as soon
        as the iterator exists), and both must see the resumed position.
        """
        self.epoch = int(epoch)
        self._skip = (int(epoch), int(skip))

    def _indices(self) -> list[int]:
        if self.shuffle:
            order = torch.randperm(
                self.num_samples, generator=torch.Generator().manual_seed(self.seed + self.epoch)
            )
            order = order.tolist()
        else:
            order = list(range(self.num_samples))
        if self.drop_last:
            order = order[: len(order) - len(order) % self.world_size]
        return order[self.rank :: self.world_size]

    def __iter__(self) -> Iterator[int]:
        epoch, skip = self._skip
        if epoch != self.epoch:
            self._skip, skip = (-1, 0), 0
        return iter(self._indices()[skip:])

    def __len__(self) -> int:
        if self.drop_last:
            return self.num_samples // self.world_size
        return len(range(self.rank, self.num_samples, self.world_size))


def seed_worker(worker_id: int) -> None:
    """Seed numpy and ``random`` in a DataLoader worker from its torch seed (distinct per worker and rank)."""
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)


class ResumableDataLoader(DataLoader):
    """A DataLoader over a :class:`ShardedSampler` with Lightning's ``state_dict`` / ``load_state_dict``.

    Args:
        progress: ``() -> (epoch, batches already trained in it, batches per epoch)``, read when a checkpoint
            is written: the trainer's own counters, since the loader itself runs ahead (prefetching).
        *args, **kwargs: as :class:`~torch.utils.data.DataLoader`; ``sampler`` must be a
            :class:`ShardedSampler` and ``batch_size`` an int.
    """

    def __init__(self, *args, progress: Callable[[], tuple[int, int]], **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if not isinstance(self.sampler, ShardedSampler) or self.batch_size is None:
            raise TypeError("ResumableDataLoader needs a ShardedSampler and an integer batch_size")
        self._progress = progress

    def state_dict(self) -> dict:
        epoch, batches, per_epoch = self._progress()
        if batches >= per_epoch:  # written at an epoch's end: the next epoch starts from its beginning
            epoch, batches = epoch + 1, 0
        return {
            "epoch": int(epoch),
            "batches": int(batches),
            "seed": self.sampler.seed,
            "world_size": self.sampler.world_size,
            "batch_size": self.batch_size,
        }

    def load_state_dict(self, state: dict) -> None:
        same = (state.get("seed"), state.get("world_size"), state.get("batch_size")) == (
            self.sampler.seed,
            self.sampler.world_size,
            self.batch_size,
        )
        if not same:
            raise ValueError(
                f"cannot resume the data order mid-epoch: the checkpoint was written with seed "
                f"{state.get('seed')}, {state.get('world_size')} processes and batch size "
                f"{state.get('batch_size')}, "
                f"this run has {self.sampler.seed}, {self.sampler.world_size} and {self.batch_size}"
            )
        self.sampler.resume(state["epoch"], state["batches"] * self.batch_size)
