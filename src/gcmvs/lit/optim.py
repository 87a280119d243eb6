"""The reference optimiser schedule: linear warm-up, then multi-step decay, stepped every iteration.

GC-MVSNet (as CasMVSNet / TransMVSNet) trains with Adam (coupled L2 weight decay) and ``WarmupMultiStepLR``:
the learning-rate factor at iteration ``i`` is ::

    warmup(i) · gamma ^ #{m in milestones : m <= i},   warmup(i) = f + (1 - f) · i / W  for i < W, else 1

with ``f = 1/3`` and ``W = 500`` iterations, and milestones given in epochs and converted to iterations with
the number of optimiser steps per epoch.
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence

from torch.optim import Optimizer
from torch.optim.lr_scheduler import LambdaLR

__all__ = ["lr_factor", "warmup_multistep"]


def lr_factor(
    step: int, milestones: Sequence[int], gamma: float, warmup_iters: int, warmup_factor: float
) -> float:
    """Learning-rate multiplier at optimiser step ``step`` (module docstring); ``milestones`` in steps,
    sorted."""
    decay = gamma ** bisect_right(milestones, step)
    if step >= warmup_iters:
        return decay
    alpha = step / warmup_iters
    return (warmup_factor * (1 - alpha) + alpha) * decay


def warmup_multistep(
    optimizer: Optimizer,
    steps_per_epoch: int,
    milestones: Sequence[float],
    gamma: float,
    warmup_iters: int = 500,
    warmup_factor: float = 1 / 3,
) -> LambdaLR:
    """The reference scheduler, to be stepped after every optimiser step.

    Args:
        optimizer: the optimiser whose learning rates are scaled.
        steps_per_epoch: optimiser steps in one epoch (a milestone of e epochs is step ``round(e · that)``).
        milestones: epochs after which the rate is multiplied by ``gamma`` (may be fractional).
        gamma: decay factor (the reference's ``"8,12,16,20:2"`` is milestones (8, 12, 16, 20), gamma 1/2).
        warmup_iters: length of the linear warm-up in steps (0: none).
        warmup_factor: factor at step 0.
    """
    if steps_per_epoch < 1:
        raise ValueError(f"warmup_multistep: steps_per_epoch must be >= 1, got {steps_per_epoch}")
    if list(milestones) != sorted(milestones):
        raise ValueError(f"warmup_multistep: milestones must be increasing, got {list(milestones)}")
    if not 0 < gamma or warmup_iters < 0 or not 0 < warmup_factor <= 1:
        raise ValueError(
            f"warmup_multistep: need gamma > 0, warmup_iters >= 0 and 0 < warmup_factor <= 1, "
            f"got {gamma}, {warmup_iters}, {warmup_factor}"
        )
    steps = [round(e * steps_per_epoch) for e in milestones]
    return LambdaLR(optimizer, lambda step: lr_factor(step, steps, gamma, warmup_iters, warmup_factor))
