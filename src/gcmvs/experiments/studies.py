"""``python -m gcmvs.experiments.studies {convergence,stability,warmstart} [--seeds 0 1 2] [--out DIR]
[--steps N] [--pretrain-steps P]``.

Three studies in miniature (CPU, synthetic BlendedMVS-layout scenes, 32x64 images, N = 3, M = 4,
16/8/8 planes):

- **convergence**: GC-MVSNet with and without the GC penalty, TransMVSNet-B with and without it (the
  ``conf/pipeline`` rows), validation EPE over training steps; per seed, the steps the GC model needs to reach
  the no-GC model's final validation EPE, as a fraction of the no-GC run's steps (:func:`reach_ratio`).
- **stability**: GC-MVSNet with GroupNorm + weight standardisation (``model.norm=gn_ws``) vs BatchNorm
  (``model.norm=bn``) at batch 1; the spread across seeds of each variant's validation curves
  (:func:`curve_spread`).
- **warmstart**: GC where it can act. On easy scenes (``data.style=easy``) a no-GC network is trained for
  ``--pretrain-steps`` (``OUT/runs/pretrain``, seed 0); both arms then start from its weights
  (``OUT/warmstart.ckpt``, a fresh optimiser) and train ``--steps`` more with (``gc``) and without
  (``no_gc``) the GC penalty, per seed ``k`` the same data order ``data.seed=k`` for both arms. Besides the
  curves and the ratio of the convergence study: per-pixel error histograms of consistent vs inconsistent
  pixels (stage 3, validation set) at the warm start and at each arm's end (:func:`error_histograms`).

Every run is ``python -m gcmvs.train`` in a subprocess, one after the other, in
``OUT/runs/<variant>_seed<k>``; a finished run is reused and an unfinished one resumes from its newest
checkpoint, so rerunning an interrupted study continues it. Same data, same validation batches and settings
for every variant; the seed sets the initialisation and the data order. Writes ``OUT/curves.csv``
(``study,variant,seed,step,metric,value``: every validation metric after ``step`` optimiser steps),
``OUT/summary.json`` and ``OUT/<study>.png`` (mean curve and the seeds' min-max band per variant).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import shutil
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from gcmvs.atomic import atomic_path, atomic_write
from gcmvs.cli import HelpFormatter, plain
from gcmvs.runs import CSV_LOG, is_finished, newest_checkpoint

Curve = list[tuple[int, float]]  # (optimiser steps taken, validation value), increasing steps
CURVES_HEADER = ["study", "variant", "seed", "step", "metric", "value"]

# The miniature setting shared by every run of both studies (sizes chosen for a shared 2-core CPU).
MINIATURE = [
    "data=synthetic_blendedmvs",
    "data.height=32",
    "data.width=64",
    "data.num_views_net=3",
    "gc.num_gc_views=4",
    "model.ndepths=[16,8,8]",
    "data.batch_size=1",
    "data.num_workers=0",
    "monitor=val/epe_intervals",
    "trainer.max_epochs=-1",
    "trainer.check_val_every_n_epoch=null",
    "trainer.limit_val_batches=4",
    "trainer.num_sanity_val_steps=0",
    "trainer.enable_model_summary=false",
    "module.lr_milestones=[1000]",
    # only the newest step checkpoint (what resuming needs): 18 runs stay small on disk
    "callbacks.epochs=null",
    "callbacks.best=null",
    "callbacks.figures=null",
    "callbacks.progress=null",
]


class StudyError(Exception):
    """A study cannot go on: a training failed or a log is unreadable (the message names the file)."""


@dataclass(frozen=True)
class Study:
    metric: str  # what the analysis and the figure's panels are about
    variants: dict[str, list[str]]  # name -> its `gcmvs.train` overrides
    panels: list[tuple[str, list[str]]]  # figure panels: (metric, variants drawn in it)
    pairs: list[tuple[str, str]] = ()  # convergence: (GC variant, no-GC variant)


STUDIES = {
    "convergence": Study(
        metric="val/epe_intervals",
        variants={
            "gcmvsnet": ["+pipeline=gcmvsnet"],
            "gcmvsnet_no_gc": ["+pipeline=gcmvsnet_no_gc"],
            "transmvsnet_b_gc": ["+pipeline=transmvsnet_b_gc"],
            "transmvsnet_b": ["+pipeline=transmvsnet_b"],
        },
        panels=[
            ("val/epe_intervals", ["gcmvsnet", "gcmvsnet_no_gc"]),
            ("val/epe_intervals", ["transmvsnet_b_gc", "transmvsnet_b"]),
        ],
        pairs=[("gcmvsnet", "gcmvsnet_no_gc"), ("transmvsnet_b_gc", "transmvsnet_b")],
    ),
    "stability": Study(
        metric="val/loss",
        variants={
            "gn_ws": ["+pipeline=gcmvsnet", "model.norm=gn_ws"],
            "bn": ["+pipeline=gcmvsnet", "model.norm=bn"],
        },
        panels=[("val/loss", ["gn_ws", "bn"]), ("val/epe_intervals", ["gn_ws", "bn"])],
    ),
}


# --- analysis (pure functions)
def steps_to_reach(curve: Curve, target: float) -> int | None:
    """The first step at which the validation value is <= ``target``; None if it never is."""
    return next((step for step, value in curve if value <= target), None)


def reach_ratio(gc_curve: Curve, base_curve: Curve) -> dict:
    """How soon the GC run reaches the no-GC run's final value, relative to the no-GC run's length.

    ``ratio = steps_to_reach(gc_curve, base final value) / base final step``: 0.5 means the GC model got to
    the error the baseline ended with in half the baseline's steps; ``ratio`` is None when it never does
    (within the steps it was trained: then ``reached`` is False).
    """
    if not gc_curve or not base_curve:
        raise ValueError("reach_ratio: empty curve")
    base_steps, target = base_curve[-1]
    steps = steps_to_reach(gc_curve, target)
    return {
        "target": target,
        "base_steps": base_steps,
        "gc_steps": steps,
        "reached": steps is not None,
        "ratio": None if steps is None else steps / base_steps,
    }


def spread(values: Sequence[float | None]) -> dict:
    """Mean, sample standard deviation (ddof 1; 0 for one value), min and max of the values that are not None;
    ``n`` of them out of ``total``."""
    kept = np.asarray([v for v in values if v is not None], dtype=np.float64)
    if kept.size == 0:
        return {"n": 0, "total": len(values), "mean": None, "std": None, "min": None, "max": None}
    std = float(kept.std(ddof=1)) if kept.size > 1 else 0.0
    return {
        "n": int(kept.size),
        "total": len(values),
        "mean": float(kept.mean()),
        "std": std,
        "min": float(kept.min()),
        "max": float(kept.max()),
    }


def seed_band(curves: Sequence[Curve]) -> dict[str, np.ndarray]:
    """The band of the seeds' curves of one variant: :func:`spread` across seeds at every step any curve has
    (the one definition, for the study figures and the notebooks).

    Returns:
        ``{"step", "mean", "std", "low", "high", "n"}``, arrays [S] over the sorted steps: mean, sample
        standard deviation (ddof 1; 0 for one value), min and max of the finite values logged at that step,
        and how many there are (``n``; the steps every seed has: ``n == len(curves)``); NaN mean / low /
        high and std 0 where none is finite.
    """
    by_step: dict[int, list[float | None]] = {}
    for curve in curves:
        for step, value in curve:
            by_step.setdefault(step, []).append(value if math.isfinite(value) else None)
    steps = sorted(by_step)
    stats = [spread(by_step[s]) for s in steps]
    column = {
        k: np.array([math.nan if st[k] is None else st[k] for st in stats], dtype=np.float64)
        for k in ("mean", "min", "max")
    }
    return {
        "step": np.array(steps, dtype=np.int64),
        "mean": column["mean"],
        "std": np.array([st["std"] or 0.0 for st in stats], dtype=np.float64),
        "low": column["min"],
        "high": column["max"],
        "n": np.array([st["n"] for st in stats], dtype=int),
    }


def _common(band: dict[str, np.ndarray], seeds: int) -> dict[str, np.ndarray]:
    """The band at the steps where every one of the ``seeds`` curves has a finite value."""
    keep = band["n"] == seeds
    return {k: v[keep] for k, v in band.items()}


def curve_spread(curves: Sequence[Curve]) -> dict:
    """How far apart the seeds' curves of one variant are, at the steps they all have.

    ``mean_std``: the across-seed standard deviation (ddof 1) at each step, averaged over the steps;
    ``max_std``: its largest value; ``final``: :func:`spread` of the seeds' final values (its max - min is the
    final range).
    """
    band = _common(seed_band(curves), len(curves))
    stds = band["std"].tolist()
    final = spread([c[-1][1] for c in curves])
    return {
        "steps": len(stds),
        "mean_std": float(np.mean(stds)) if stds else None,
        "max_std": max(stds) if stds else None,
        "final": final,
        "final_range": None if final["n"] == 0 else final["max"] - final["min"],
    }


# --- runs and logs
def run_overrides(study: Study, variant: str, seed: int, steps: int) -> list[str]:
    """The ``gcmvs.train`` overrides of one run: validation (and a resumable checkpoint) every ~steps/10."""
    every = max(1, steps // 10)
    return [
        *MINIATURE,
        *study.variants[variant],
        f"seed={seed}",
        f"data.seed={seed}",
        f"trainer.max_steps={steps}",
        f"trainer.val_check_interval={every}",
        f"trainer.log_every_n_steps={every}",
        f"callbacks.steps.every_n_train_steps={every}",
        f"module.warmup_iters={every}",
    ]


def run_logs(run_dir: Path) -> list[Path]:
    """The CSV logs of a run, oldest first: those kept from before each resume (see :func:`train`), then the
    current ``csv/metrics.csv``; only the files that exist."""
    current = run_dir / CSV_LOG
    kept = sorted(
        current.parent.glob("metrics.before-resume-*.csv"), key=lambda p: int(p.stem.rsplit("-", 1)[1])
    )
    logs = [*kept, current] if current.is_file() else kept
    if not logs:
        raise StudyError(f"{current}: cannot read the training log (no such file)")
    return logs


def train(run_dir: Path, overrides: list[str]) -> None:
    """Run (or resume) one training unless ``run_dir`` holds a finished one."""
    if is_finished(run_dir):
        print(f"reusing {run_dir}", flush=True)
        return
    log = run_dir / CSV_LOG
    if log.is_file():  # Lightning's CSVLogger deletes it when the run resumes: keep what was logged so far
        kept = len(list(log.parent.glob("metrics.before-resume-*.csv")))
        os.replace(log, log.with_name(f"metrics.before-resume-{kept}.csv"))
    print(f"training {run_dir}", flush=True)
    proc = subprocess.run(
        [sys.executable, "-m", "gcmvs.train", *overrides, f"hydra.run.dir={run_dir}"],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0 or not is_finished(run_dir):
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-15:])
        raise StudyError(f"training in {run_dir} failed (exit {proc.returncode}):\n{tail}")


def read_curves(*csv_paths: Path) -> dict[str, Curve]:
    """Every ``val/`` metric of Lightning CSV logs (one run's, oldest first) as a curve over optimiser steps.

    Lightning logs a validation at the 0-based index of the last training batch, so ``step + 1`` is the number
    of optimiser steps behind it; a resumed run repeats some rows, and the last one of a step wins.
    """
    found: dict[str, dict[int, float]] = {}
    for csv_path in csv_paths:
        try:
            with open(csv_path, newline="") as f:
                rows = list(csv.DictReader(f))
        except OSError as err:
            raise StudyError(f"{csv_path}: cannot read the training log ({err.strerror})") from None
        for line, row in enumerate(rows, start=2):
            for key, text in row.items():
                if key and key.startswith("val/") and text not in (None, ""):
                    try:
                        found.setdefault(key, {})[int(row["step"]) + 1] = float(text)
                    except (KeyError, TypeError, ValueError):
                        raise StudyError(
                            f"{csv_path}, line {line}: no integer step or a non-number {key}={text!r}"
                        ) from None
    if not found:
        raise StudyError(f"{csv_paths[-1]}: no validation metrics (val/...) logged")
    return {key: sorted(values.items()) for key, values in found.items()}


# --- outputs
def curves_csv(name: str, curves: Mapping[tuple[str, int], Mapping[str, Curve]]) -> bytes:
    """``curves[(variant, seed)][metric]`` as the contract CSV."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CURVES_HEADER)
    for (variant, seed), metrics in curves.items():
        for metric in sorted(metrics):
            for step, value in metrics[metric]:
                writer.writerow([name, variant, seed, step, metric, repr(value)])
    return out.getvalue().encode()


def summarise(
    name: str,
    study: Study,
    curves: Mapping[tuple[str, int], Mapping[str, Curve]],
    seeds: Sequence[int],
    steps: int,
) -> dict:
    """``summary.json``: settings, each variant's final values and the study's own analysis."""

    def of(variant: str, metric: str) -> list[Curve]:
        return [curves[(variant, s)][metric] for s in seeds]

    summary = {
        "study": name,
        "metric": study.metric,
        "seeds": list(seeds),
        "steps": steps,
        "settings": MINIATURE,
        "variants": {v: study.variants[v] for v in study.variants},
        "final": {v: spread([c[-1][1] for c in of(v, study.metric)]) for v in study.variants},
    }
    if study.pairs:
        summary["ratio_definition"] = " ".join(reach_ratio.__doc__.split("\n\n")[1].split())
        summary["pairs"] = {}
        for gc, base in study.pairs:
            per_seed = {
                str(s): reach_ratio(curves[(gc, s)][study.metric], curves[(base, s)][study.metric])
                for s in seeds
            }
            summary["pairs"][f"{gc} vs {base}"] = {
                "per_seed": per_seed,
                "ratio": spread([r["ratio"] for r in per_seed.values()]),
            }
    else:
        summary["spread"] = {
            v: {m: curve_spread(of(v, m)) for m in sorted({p[0] for p in study.panels})}
            for v in study.variants
        }
    return summary


def _band_panel(
    ax,
    curves: Mapping[tuple[str, int], Mapping[str, Curve]],
    variants: Sequence[str],
    seeds: Sequence[int],
    metric: str,
    xlabel: str,
) -> None:
    """Each variant's mean curve of ``metric`` over ``seeds`` with its min-max band, on ``ax``."""
    for variant in variants:
        band = _common(seed_band([curves[(variant, s)][metric] for s in seeds]), len(seeds))
        (line,) = ax.plot(band["step"], band["mean"], marker=".", label=variant)
        ax.fill_between(
            band["step"], band["low"], band["high"], color=line.get_color(), alpha=0.2, linewidth=0
        )
    ax.set_xlabel(xlabel)
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    ax.legend()


def figure(
    name: str, study: Study, curves: Mapping[tuple[str, int], Mapping[str, Curve]], seeds: Sequence[int]
) -> bytes:
    """One panel per (metric, variants): each variant's mean curve over seeds and the min-max band (PNG)."""
    fig = Figure(figsize=(5.0 * len(study.panels), 3.6))
    for i, (metric, variants) in enumerate(study.panels):
        _band_panel(
            fig.add_subplot(1, len(study.panels), i + 1), curves, variants, seeds, metric, "training steps"
        )
    fig.suptitle(f"{name}: mean over seeds {list(seeds)}, band = min-max across seeds")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def run_study(name: str, seeds: Sequence[int], out: Path, steps: int) -> dict:
    """Train what is missing, then write ``curves.csv``, ``summary.json`` and ``<name>.png`` into ``out``."""
    study = STUDIES[name]
    curves: dict[tuple[str, int], dict[str, Curve]] = {}
    for seed in seeds:
        for variant in study.variants:
            run_dir = out / "runs" / f"{variant}_seed{seed}"
            train(run_dir, run_overrides(study, variant, seed, steps))
            curves[(variant, seed)] = read_curves(*run_logs(run_dir))
            missing = {m for m, _ in study.panels} - set(curves[(variant, seed)])
            if missing:
                raise StudyError(f"{run_dir / 'csv' / 'metrics.csv'}: no {sorted(missing)} logged")
    summary = summarise(name, study, curves, seeds, steps)
    atomic_write(out / "curves.csv", curves_csv(name, curves))
    atomic_write(out / "summary.json", (json.dumps(summary, indent=2, allow_nan=False) + "\n").encode())
    atomic_write(out / f"{name}.png", figure(name, study, curves, seeds))
    return summary


# --- warm start: GC where the network is already consistent on most pixels
# Easy scenes (gcmvs.data.synthetic.layouts.STYLES) on which the no-GC network gets within ~2 depth intervals
# and >= 50 % consistent stage-3 pixels on this CPU; 9 scenes (8 training, 1 validation) against overfitting.
WARMSTART = [
    *(o for o in MINIATURE if not o.startswith("trainer.limit_val_batches")),
    "data.style=easy",
    "data.scenes=9",
    "trainer.limit_val_batches=8",
    "+pipeline=gcmvsnet",
]
#: ξp ≡ 1: exactly the loss of ``gc=off``, but the GC module still runs, so the no-GC runs log how consistent
#: they are (``val/stage{k}/inconsistent_pct``) like the GC runs.
NO_GC = ["gc.max_penalty=1"]
ARMS = {"gc": [], "no_gc": NO_GC}
WARMSTART_PRETRAIN, WARMSTART_STEPS = 300, 30  # defaults of --pretrain-steps and --steps
WARMSTART_WARMUP = 10  # steps of learning-rate warm-up of the fresh optimiser after the warm start
REGIME_EPE = 2.0  # the warm start is "where GC acts" when the val EPE (intervals) is at most this ...
REGIME_CONSISTENT_PCT = 50.0  # ... and at least this share of the stage-3 (pixel, view) pairs is consistent
GC_MAX_PENALTY = 2.0  # the GC arm's ξp range [1, 2] (gc/default), also used to weigh the histograms
HIST_EDGES = np.geomspace(1e-2, 1e2, 25)  # |error| in depth intervals; the end bins take what lies outside
CONSISTENT = "val/stage3/consistent_pct"


def _validation_every(steps: int) -> list[str]:
    every = max(1, steps // 10)
    return [
        f"trainer.max_steps={steps}",
        f"trainer.val_check_interval={every}",
        f"trainer.log_every_n_steps={every}",
        f"callbacks.steps.every_n_train_steps={every}",
    ]


def pretrain_overrides(steps: int) -> list[str]:
    """The no-GC run the arms start from (seed 0, its own warm-up)."""
    return [
        *WARMSTART,
        *NO_GC,
        "seed=0",
        "data.seed=0",
        *_validation_every(steps),
        f"module.warmup_iters={max(1, steps // 10)}",
    ]


def arm_overrides(arm: str, seed: int, steps: int, warm_ckpt: Path) -> list[str]:
    """One arm's continuation: the warm-start weights, a fresh optimiser, data order ``data.seed=seed``.

    The two arms of a seed differ only in the GC keys of :data:`ARMS`.
    """
    return [
        *WARMSTART,
        *ARMS[arm],
        f"seed={seed}",
        f"data.seed={seed}",
        f"init_ckpt={warm_ckpt.resolve()}",
        *_validation_every(steps),
        f"module.warmup_iters={WARMSTART_WARMUP}",
    ]


def with_consistent(curves: Mapping[str, Curve]) -> dict[str, Curve]:
    """Adds ``val/stage3/consistent_pct`` = 100 − ``val/stage3/inconsistent_pct`` (share of judged pairs)."""
    out = dict(curves)
    if "val/stage3/inconsistent_pct" in curves:
        out[CONSISTENT] = [(step, 100.0 - v) for step, v in curves["val/stage3/inconsistent_pct"]]
    return out


def regime_step(
    curves: Mapping[str, Curve], epe: float = REGIME_EPE, consistent_pct: float = REGIME_CONSISTENT_PCT
) -> int | None:
    """The first validation step with EPE <= ``epe`` and consistent pairs >= ``consistent_pct`` (or None)."""
    ok = dict(curves.get(CONSISTENT, []))
    return next(
        (
            step
            for step, value in curves["val/epe_intervals"]
            if value <= epe and ok.get(step, -math.inf) >= consistent_pct
        ),
        None,
    )


def error_histogram(err: np.ndarray, count: np.ndarray, max_penalty: float, num_views: int) -> dict:
    """Where GC puts its weight: stage-3 errors of consistent (``count == 0``) vs inconsistent pixels.

    Args:
        err: [P] |estimate − GT| of the valid pixels, depth intervals.
        count: [P] inconsistent views per pixel (0..M), of the same estimate.
        max_penalty, num_views: ξp = 1 + (max_penalty − 1) · count / M, the weight the GC loss gives a pixel.

    Returns:
        ``edges`` and, per group (``consistent``, ``inconsistent``), the pixel ``counts`` per bin of
        :data:`HIST_EDGES` (the end bins include what lies beyond), ``pixels``, ``mean_err`` and
        ``median_err``; ``consistent_pixel_pct``; ``weight_share_inconsistent``: the share of the GC weight
        Σ ξp that the inconsistent pixels carry (compare with their share of the pixels).
    """
    xi = 1.0 + (max_penalty - 1.0) * count / num_views
    bins = np.clip(np.searchsorted(HIST_EDGES, err, side="right") - 1, 0, len(HIST_EDGES) - 2)
    out = {"edges": HIST_EDGES.tolist()}
    for name, sel in (("consistent", count == 0), ("inconsistent", count > 0)):
        e = err[sel]
        out[name] = {
            "counts": np.bincount(bins[sel], minlength=len(HIST_EDGES) - 1).tolist(),
            "pixels": int(sel.sum()),
            "mean_err": float(e.mean()) if e.size else None,
            "median_err": float(np.median(e)) if e.size else None,
        }
    out["consistent_pixel_pct"] = 100.0 * out["consistent"]["pixels"] / max(1, err.size)
    out["weight_share_inconsistent"] = float(xi[count > 0].sum() / xi.sum()) if err.size else None
    return out


def _validation_errors(run_dir: Path, ckpt: Path, batches: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Stage-3 |error| (intervals) and inconsistent-view counts of ``ckpt``'s network on the first
    ``batches`` validation batches of ``run_dir``'s configuration (in this process).

    Returns:
        err [P], count [P] over the valid pixels, and M.
    """
    import torch
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from gcmvs.models.checkpoint import load_weights

    cfg = OmegaConf.load(run_dir / "run_config.yaml")
    OmegaConf.update(cfg, "paths.root_dir", os.getcwd())  # what ${hydra:runtime.cwd} was for the run
    OmegaConf.update(cfg, "gc.max_penalty", GC_MAX_PENALTY)  # the counts do not depend on it
    datamodule, model, penalty = instantiate(cfg.data), instantiate(cfg.model), instantiate(cfg.gc)
    load_weights(model, ckpt).eval()
    datamodule.prepare_data()
    datamodule.setup("validate")
    errs, counts = [], []
    m = penalty.num_gc_views
    with torch.no_grad():
        for i, batch in enumerate(datamodule.val_dataloader()):
            if i >= batches:
                break
            depth = model(batch)["stage3"]["depth"]
            xi, _ = penalty("stage3", depth, batch)
            mask = batch["mask"]["stage3"] > 0.5
            err = (depth - batch["depth"]["stage3"]).abs() / batch["depth_interval"][:, None, None]
            errs.append(err[mask].double().numpy())
            counts.append(torch.round((xi[mask] - 1) * m).long().numpy())  # ξp = 1 + count / M exactly
    return np.concatenate(errs), np.concatenate(counts), m


def run_warmstart(
    seeds: Sequence[int], out: Path, pretrain_steps: int, steps: int, hist_batches: int = 8
) -> dict:
    """Pretrain, warm-start both arms per seed; write ``curves.csv``, ``summary.json``, ``warmstart.png``."""
    pre_dir = out / "runs" / "pretrain"
    train(pre_dir, pretrain_overrides(pretrain_steps))
    warm = out / "warmstart.ckpt"
    if not warm.is_file():  # the pretrain run is finished: its newest step checkpoint is its last step
        newest = newest_checkpoint(pre_dir)
        if newest is None:
            raise StudyError(f"{pre_dir}: finished, but no step checkpoint to warm-start from")
        with atomic_path(warm) as tmp:
            shutil.copyfile(newest, tmp)
    pre_curves = with_consistent(read_curves(*run_logs(pre_dir)))
    curves: dict[tuple[str, int], dict[str, Curve]] = {}
    for seed in seeds:
        for arm in ARMS:
            run_dir = out / "runs" / f"{arm}_seed{seed}"
            train(run_dir, arm_overrides(arm, seed, steps, warm))
            curves[(arm, seed)] = with_consistent(read_curves(*run_logs(run_dir)))
            if CONSISTENT not in curves[(arm, seed)]:
                raise StudyError(f"{run_dir / 'csv' / 'metrics.csv'}: no val/stage3/inconsistent_pct logged")

    def measured(runs: Sequence[tuple[Path, Path]]) -> dict:  # (run folder, checkpoint) pooled
        got = [_validation_errors(run_dir, ckpt, hist_batches) for run_dir, ckpt in runs]
        return error_histogram(
            np.concatenate([g[0] for g in got]),
            np.concatenate([g[1] for g in got]),
            GC_MAX_PENALTY,
            got[0][2],
        )

    hists = {"warm_start": measured([(pre_dir, warm)])}
    for arm in ARMS:
        arm_dirs = [out / "runs" / f"{arm}_seed{s}" for s in seeds]
        hists[arm] = measured([(d, newest_checkpoint(d)) for d in arm_dirs])
    summary = summarise_warmstart(pre_curves, curves, hists, seeds, pretrain_steps, steps)
    summary["minutes"] = {
        d.name: log_minutes(d / "train.log")
        for d in [pre_dir, *(out / "runs" / f"{a}_seed{s}" for s in seeds for a in ARMS)]
    }
    atomic_write(out / "curves.csv", curves_csv("warmstart", {("pretrain", 0): pre_curves, **curves}))
    atomic_write(out / "summary.json", (json.dumps(summary, indent=2, allow_nan=False) + "\n").encode())
    atomic_write(out / "warmstart.png", warmstart_figure(curves, hists, seeds))
    return summary


def log_minutes(log_path: Path) -> float | None:
    """Wall-clock minutes from the first to the last timestamped line of a ``train.log`` (a resumed run's
    log spans its interruption too); None without two timestamps."""
    from datetime import datetime

    stamps = []
    try:
        for line in log_path.read_text(errors="replace").splitlines():
            try:
                stamps.append(datetime.strptime(line[1:24], "%Y-%m-%d %H:%M:%S,%f"))
            except ValueError:
                continue  # a continuation line (tracebacks, multi-line messages)
    except OSError:
        return None
    return (stamps[-1] - stamps[0]).total_seconds() / 60 if len(stamps) > 1 else None


def summarise_warmstart(
    pre_curves: Mapping[str, Curve],
    curves: Mapping[tuple[str, int], Mapping[str, Curve]],
    hists: Mapping[str, dict],
    seeds: Sequence[int],
    pretrain_steps: int,
    steps: int,
) -> dict:
    """``summary.json`` of the warm-start study."""
    metric = "val/epe_intervals"
    per_seed = {str(s): reach_ratio(curves[("gc", s)][metric], curves[("no_gc", s)][metric]) for s in seeds}
    pre_final = {m: c[-1][1] for m, c in pre_curves.items() if m in (metric, CONSISTENT)}
    return {
        "study": "warmstart",
        "metric": metric,
        "seeds": list(seeds),
        "steps": steps,
        "pretrain_steps": pretrain_steps,
        "settings": WARMSTART,
        "arms": ARMS,
        "regime": {
            "epe_max": REGIME_EPE,
            "consistent_pct_min": REGIME_CONSISTENT_PCT,
            "pretrain_first_step": regime_step(pre_curves),
            "pretrain_final": pre_final,
            "warm_start_in_regime": (
                pre_final.get(metric, math.inf) <= REGIME_EPE
                and pre_final.get(CONSISTENT, -math.inf) >= REGIME_CONSISTENT_PCT
            ),
        },
        "final": {
            arm: {m: spread([curves[(arm, s)][m][-1][1] for s in seeds]) for m in (metric, CONSISTENT)}
            for arm in ARMS
        },
        "ratio_definition": " ".join(reach_ratio.__doc__.split("\n\n")[1].split()),
        "pairs": {
            "gc vs no_gc": {"per_seed": per_seed, "ratio": spread([r["ratio"] for r in per_seed.values()])}
        },
        "histograms": dict(hists),
    }


def warmstart_figure(
    curves: Mapping[tuple[str, int], Mapping[str, Curve]], hists: Mapping[str, dict], seeds: Sequence[int]
) -> bytes:
    """Val EPE and consistent share per arm (mean, min-max band), and the error histograms (PNG)."""
    fig = Figure(figsize=(14.0, 3.8))
    for i, metric in enumerate(("val/epe_intervals", CONSISTENT)):
        _band_panel(fig.add_subplot(1, 3, i + 1), curves, ARMS, seeds, metric, "steps after the warm start")
    ax = fig.add_subplot(1, 3, 3)
    centres = np.sqrt(HIST_EDGES[1:] * HIST_EDGES[:-1])
    for name, style in (("warm_start", "-"), ("gc", "--"), ("no_gc", ":")):
        for group, colour in (("consistent", "tab:green"), ("inconsistent", "tab:red")):
            total = max(1, hists[name]["consistent"]["pixels"] + hists[name]["inconsistent"]["pixels"])
            ax.plot(
                centres,
                np.asarray(hists[name][group]["counts"]) / total,
                style,
                color=colour,
                label=f"{name}, {group}",
            )
    ax.set_xscale("log")
    ax.set_xlabel("stage-3 |error| (depth intervals)")
    ax.set_ylabel("share of valid pixels")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.suptitle(f"warm start: mean over seeds {list(seeds)}, band = min-max; histograms pooled over seeds")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    return buf.getvalue()


def _report(summary: dict) -> str:
    def num(x: float | None) -> str:
        return "n/a" if x is None or not math.isfinite(x) else f"{x:.3g}"

    lines = [f"{summary['study']} ({summary['metric']}, seeds {summary['seeds']}, {summary['steps']} steps)"]
    if "regime" in summary:
        r = summary["regime"]
        lines.append(
            f"  pretrain ({summary['pretrain_steps']} steps): final {r['pretrain_final']}; in the "
            f"regime from step {r['pretrain_first_step']}"
        )
    for variant, final in summary["final"].items():
        final = final.get(summary["metric"], final)
        lines.append(
            f"  {variant}: final {num(final['mean'])} (min {num(final['min'])}, max {num(final['max'])})"
        )
    for name, h in summary.get("histograms", {}).items():
        lines.append(
            f"  {name}: {num(h['consistent_pixel_pct'])} % consistent pixels, mean error "
            f"consistent {num(h['consistent']['mean_err'])} / inconsistent "
            f"{num(h['inconsistent']['mean_err'])} intervals, GC weight share of inconsistent "
            f"pixels {num(h['weight_share_inconsistent'])}"
        )
    for pair, result in summary.get("pairs", {}).items():
        per_seed = ", ".join(
            num(r["ratio"]) if r["reached"] else "not reached" for r in result["per_seed"].values()
        )
        r = result["ratio"]
        lines.append(
            f"  {pair}: ratio {num(r['mean'])} ± {num(r['std'])} (min {num(r['min'])}, max "
            f"{num(r['max'])}; reached in {r['n']}/{r['total']} seeds: {per_seed})"
        )
    for variant, metrics in summary.get("spread", {}).items():
        for metric, s in metrics.items():
            lines.append(
                f"  {variant} {metric}: mean across-seed std {num(s['mean_std'])}, final range "
                f"{num(s['final_range'])}"
            )
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m gcmvs.experiments.studies",
        description=plain(__doc__.split("\n\n")[0]),
        formatter_class=HelpFormatter,
    )
    parser.add_argument("study", choices=sorted([*STUDIES, "warmstart"]), help="the study (module docstring)")
    parser.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=[0, 1, 2],
        help="one run per variant and seed (initialisation and data order)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="the study's folder: runs, curves, summary, figure (default: outputs/studies/<study>)",
    )
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help="training steps per run (default 60; warmstart: per arm, default 30)",
    )
    parser.add_argument(
        "--pretrain-steps",
        type=int,
        default=WARMSTART_PRETRAIN,
        help=f"warmstart: steps of the no-GC run the arms start from (default {WARMSTART_PRETRAIN})",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    args.steps = args.steps or (WARMSTART_STEPS if args.study == "warmstart" else 60)
    if min(args.steps, args.pretrain_steps) < 1:
        parser.error(f"--steps and --pretrain-steps must be >= 1, got {args.steps}, {args.pretrain_steps}")
    if len(set(args.seeds)) != len(args.seeds):
        parser.error(f"--seeds: repeated seed in {args.seeds}")
    out = args.out or Path("outputs") / "studies" / args.study
    try:
        if args.study == "warmstart":
            summary = run_warmstart(args.seeds, out, args.pretrain_steps, args.steps)
        else:
            summary = run_study(args.study, args.seeds, out, args.steps)
    except StudyError as err:
        print(f"gcmvs.experiments.studies: error: {err}", file=sys.stderr)
        return 1
    print(_report(summary))
    print(f"wrote {out / 'curves.csv'}, {out / 'summary.json'}, {out / (args.study + '.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
