"""Side-by-side timing of gcmvs and the reference implementation on a shared machine.

The two sides take turns within each round (so that both see the same load), and the best of the rounds is
kept, in wall time and in process CPU time (user + sys of all threads, from ``time.process_time``): on a busy
machine the CPU time is the steadier of the two, and the ratio is what the benchmarks report.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping

import torch

__all__ = ["Best", "interleaved_best", "load_average", "print_side_by_side"]

Best = tuple[float, float]  # (wall s, CPU s), each the minimum over the rounds


def _sync() -> None:
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.synchronize()


def interleaved_best(
    fns: Mapping[str, Callable[[], object]], repeats: int, warmup: bool = True
) -> dict[str, Best]:
    """Best wall and CPU seconds of each function over ``repeats`` rounds, the functions taking turns.

    Args:
        fns: name -> function without arguments.
        repeats: rounds (>= 1); with ``warmup`` every function first runs once untimed (allocator, thread
            pools, autotuning).
    """
    if warmup:
        for fn in fns.values():
            fn()
    times: dict[str, list[Best]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            _sync()
            wall, cpu = time.perf_counter(), time.process_time()
            fn()
            _sync()
            times[name].append((time.perf_counter() - wall, time.process_time() - cpu))
    return {name: (min(w for w, _ in t), min(c for _, c in t)) for name, t in times.items()}


def load_average() -> str:
    """The 1-, 5- and 15-minute load averages (as ``uptime`` prints them) and the CPU count."""
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f}, {five:.2f}, {fifteen:.2f} on {os.cpu_count()} CPUs"


def print_side_by_side(
    case: str, best: Mapping[str, Best], ours: str = "gcmvs", reference: str = "reference"
) -> None:
    """One line: both sides' best wall and CPU seconds and the ratios reference / gcmvs."""
    w_ours, c_ours = best[ours]
    line = f"{case}: {ours} {w_ours:.3f} s wall, {c_ours:.3f} s CPU"
    if reference in best:
        w_ref, c_ref = best[reference]
        line += (
            f" | {reference} {w_ref:.3f} s wall, {c_ref:.3f} s CPU | ratio {w_ref / w_ours:.1f}x wall, "
            f"{c_ref / c_ours:.1f}x CPU"
        )
    print(line, flush=True)
