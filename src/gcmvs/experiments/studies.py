"""``python -m gcmvs.experiments.studies {convergence,stability} [--seeds 0 1 2] [--out DIR] [--steps N]``.

Two studies in miniature (CPU, synthetic BlendedMVS-layout scenes, 32x64 images, N = 3, M = 4, 16/8/8 planes):

- **convergence**: GC-MVSNet with and without the GC penalty, TransMVSNet-B with and without it (the
  ``conf/pipeline`` rows), validation EPE over training steps; per seed, the steps the GC model needs to reach
  the no-GC model's final validation EPE, as a fraction of the no-GC run's steps (:func:`reach_ratio`).
- **stability**: GC-MVSNet with GroupNorm + weight standardisation (``model.norm=gn_ws``) vs BatchNorm
  (``model.norm=bn``) at batch 1; the spread across seeds of each variant's validation curves
  (:func:`curve_spread`).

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
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from gcmvs.data.io import atomic_write

Curve = list[tuple[int, float]]  # (optimiser steps taken, validation value), increasing steps
CURVES_HEADER = ["study", "variant", "seed", "step", "metric", "value"]

# The miniature setting shared by every run of both studies (sizes chosen for a shared 2-core CPU).
MINIATURE = ["data=synthetic_blendedmvs", "data.height=32", "data.width=64", "data.num_views_net=3",
             "gc.num_gc_views=4", "model.ndepths=[16,8,8]", "data.batch_size=1", "data.num_workers=0",
             "monitor=val/epe_intervals", "trainer.max_epochs=-1", "trainer.check_val_every_n_epoch=null",
             "trainer.limit_val_batches=4", "trainer.num_sanity_val_steps=0",
             "trainer.enable_model_summary=false", "module.lr_milestones=[1000]",
             # only the newest step checkpoint (what resuming needs): 18 runs stay small on disk
             "callbacks.epochs=null", "callbacks.best=null", "callbacks.figures=null",
             "callbacks.progress=null"]


class StudyError(Exception):
    """A study cannot go on: a training failed or a log is unreadable (the message names the file)."""


@dataclass(frozen=True)
class Study:
    metric: str                             # what the analysis and the figure's panels are about
    variants: dict[str, list[str]]          # name -> its `gcmvs.train` overrides
    panels: list[tuple[str, list[str]]]     # figure panels: (metric, variants drawn in it)
    pairs: list[tuple[str, str]] = ()       # convergence: (GC variant, no-GC variant)


STUDIES = {
    "convergence": Study(
        metric="val/epe_intervals",
        variants={"gcmvsnet": ["+pipeline=gcmvsnet"], "gcmvsnet_no_gc": ["+pipeline=gcmvsnet_no_gc"],
                  "transmvsnet_b_gc": ["+pipeline=transmvsnet_b_gc"],
                  "transmvsnet_b": ["+pipeline=transmvsnet_b"]},
        panels=[("val/epe_intervals", ["gcmvsnet", "gcmvsnet_no_gc"]),
                ("val/epe_intervals", ["transmvsnet_b_gc", "transmvsnet_b"])],
        pairs=[("gcmvsnet", "gcmvsnet_no_gc"), ("transmvsnet_b_gc", "transmvsnet_b")]),
    "stability": Study(
        metric="val/loss",
        variants={"gn_ws": ["+pipeline=gcmvsnet", "model.norm=gn_ws"],
                  "bn": ["+pipeline=gcmvsnet", "model.norm=bn"]},
        panels=[("val/loss", ["gn_ws", "bn"]), ("val/epe_intervals", ["gn_ws", "bn"])]),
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
    return {"target": target, "base_steps": base_steps, "gc_steps": steps, "reached": steps is not None,
            "ratio": None if steps is None else steps / base_steps}


def spread(values: Sequence[float | None]) -> dict:
    """Mean, sample standard deviation (ddof 1; 0 for one value), min and max of the values that are not None;
    ``n`` of them out of ``total``."""
    kept = np.asarray([v for v in values if v is not None], dtype=np.float64)
    if kept.size == 0:
        return {"n": 0, "total": len(values), "mean": None, "std": None, "min": None, "max": None}
    std = float(kept.std(ddof=1)) if kept.size > 1 else 0.0
    return {"n": int(kept.size), "total": len(values), "mean": float(kept.mean()), "std": std,
            "min": float(kept.min()), "max": float(kept.max())}


def seed_band(curves: Sequence[Curve]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean, min and max across seeds at the steps every curve has.

    Returns:
        steps [S], mean [S], low [S], high [S].
    """
    common = sorted(set.intersection(*(set(dict(c)) for c in curves))) if curves else []
    if not common:
        empty = np.zeros(0)
        return np.zeros(0, dtype=np.int64), empty, empty, empty
    values = np.asarray([[dict(c)[s] for s in common] for c in curves], dtype=np.float64)
    return np.asarray(common), values.mean(0), values.min(0), values.max(0)


def curve_spread(curves: Sequence[Curve]) -> dict:
    """How far apart the seeds' curves of one variant are, at the steps they all have.

    ``mean_std``: the across-seed standard deviation (ddof 1) at each step, averaged over the steps;
    ``max_std``: its largest value; ``final``: :func:`spread` of the seeds' final values (its max - min is the
    final range).
    """
    steps, _, _, _ = seed_band(curves)
    by_step = [[dict(c)[s] for c in curves] for s in steps]
    stds = [float(np.std(v, ddof=1)) if len(v) > 1 else 0.0 for v in by_step]
    final = spread([c[-1][1] for c in curves])
    return {"steps": len(steps), "mean_std": float(np.mean(stds)) if stds else None,
            "max_std": max(stds) if stds else None, "final": final,
            "final_range": None if final["n"] == 0 else final["max"] - final["min"]}


# --- runs and logs
def run_overrides(study: Study, variant: str, seed: int, steps: int) -> list[str]:
    """The ``gcmvs.train`` overrides of one run: validation (and a resumable checkpoint) every ~steps/10."""
    every = max(1, steps // 10)
    return [*MINIATURE, *study.variants[variant], f"seed={seed}", f"data.seed={seed}",
            f"trainer.max_steps={steps}", f"trainer.val_check_interval={every}",
            f"trainer.log_every_n_steps={every}", f"callbacks.steps.every_n_train_steps={every}",
            f"module.warmup_iters={every}"]


def _status(run_dir: Path) -> str | None:
    try:
        return json.loads((run_dir / "metrics.json").read_text()).get("status")
    except (OSError, ValueError):
        return None


def train(run_dir: Path, overrides: list[str]) -> None:
    """Run (or resume) one training unless ``run_dir`` holds a finished one."""
    if _status(run_dir) == "finished":
        print(f"reusing {run_dir}", flush=True)
        return
    print(f"training {run_dir}", flush=True)
    proc = subprocess.run([sys.executable, "-m", "gcmvs.train", *overrides, f"hydra.run.dir={run_dir}"],
                          capture_output=True, text=True)
    if proc.returncode != 0 or _status(run_dir) != "finished":
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-15:])
        raise StudyError(f"training in {run_dir} failed (exit {proc.returncode}):\n{tail}")


def read_curves(csv_path: Path) -> dict[str, Curve]:
    """Every ``val/`` metric of a Lightning CSV log as a curve over optimiser steps.

    Lightning logs a validation at the 0-based index of the last training batch, so ``step + 1`` is the number
    of optimiser steps behind it; a resumed run repeats some rows, and the last one of a step wins.
    """
    try:
        with open(csv_path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as err:
        raise StudyError(f"{csv_path}: cannot read the training log ({err.strerror})") from None
    found: dict[str, dict[int, float]] = {}
    for line, row in enumerate(rows, start=2):
        for key, text in row.items():
            if key and key.startswith("val/") and text not in (None, ""):
                try:
                    found.setdefault(key, {})[int(row["step"]) + 1] = float(text)
                except (KeyError, TypeError, ValueError):
                    raise StudyError(f"{csv_path}, line {line}: no integer step or a non-number "
                                     f"{key}={text!r}") from None
    if not found:
        raise StudyError(f"{csv_path}: no validation metrics (val/...) logged")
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


def summarise(name: str, study: Study, curves: Mapping[tuple[str, int], Mapping[str, Curve]],
              seeds: Sequence[int], steps: int) -> dict:
    """``summary.json``: settings, each variant's final values and the study's own analysis."""
    def of(variant: str, metric: str) -> list[Curve]:
        return [curves[(variant, s)][metric] for s in seeds]

    summary = {"study": name, "metric": study.metric, "seeds": list(seeds), "steps": steps,
               "settings": MINIATURE, "variants": {v: study.variants[v] for v in study.variants},
               "final": {v: spread([c[-1][1] for c in of(v, study.metric)]) for v in study.variants}}
    if study.pairs:
        summary["ratio_definition"] = " ".join(reach_ratio.__doc__.split("\n\n")[1].split())
        summary["pairs"] = {}
        for gc, base in study.pairs:
            per_seed = {str(s): reach_ratio(curves[(gc, s)][study.metric], curves[(base, s)][study.metric])
                        for s in seeds}
            summary["pairs"][f"{gc} vs {base}"] = {"per_seed": per_seed,
                                                   "ratio": spread([r["ratio"] for r in per_seed.values()])}
    else:
        summary["spread"] = {v: {m: curve_spread(of(v, m)) for m in sorted({p[0] for p in study.panels})}
                             for v in study.variants}
    return summary


def figure(name: str, study: Study, curves: Mapping[tuple[str, int], Mapping[str, Curve]],
           seeds: Sequence[int]) -> bytes:
    """One panel per (metric, variants): each variant's mean curve over seeds and the min-max band (PNG)."""
    fig = Figure(figsize=(5.0 * len(study.panels), 3.6))
    for i, (metric, variants) in enumerate(study.panels):
        ax = fig.add_subplot(1, len(study.panels), i + 1)
        for variant in variants:
            steps, mean, low, high = seed_band([curves[(variant, s)][metric] for s in seeds])
            line, = ax.plot(steps, mean, marker=".", label=variant)
            ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
        ax.set_xlabel("training steps")
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
        ax.legend()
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
            curves[(variant, seed)] = read_curves(run_dir / "csv" / "metrics.csv")
            missing = {m for m, _ in study.panels} - set(curves[(variant, seed)])
            if missing:
                raise StudyError(f"{run_dir / 'csv' / 'metrics.csv'}: no {sorted(missing)} logged")
    summary = summarise(name, study, curves, seeds, steps)
    atomic_write(out / "curves.csv", curves_csv(name, curves))
    atomic_write(out / "summary.json", (json.dumps(summary, indent=2, allow_nan=False) + "\n").encode())
    atomic_write(out / f"{name}.png", figure(name, study, curves, seeds))
    return summary


def _report(summary: dict) -> str:
    def num(x: float | None) -> str:
        return "n/a" if x is None or not math.isfinite(x) else f"{x:.3g}"

    lines = [f"{summary['study']} ({summary['metric']}, seeds {summary['seeds']}, {summary['steps']} steps)"]
    for variant, final in summary["final"].items():
        lines.append(f"  {variant}: final {num(final['mean'])} (min {num(final['min'])}, "
                     f"max {num(final['max'])})")
    for pair, result in summary.get("pairs", {}).items():
        per_seed = ", ".join(num(r["ratio"]) if r["reached"] else "not reached"
                             for r in result["per_seed"].values())
        r = result["ratio"]
        lines.append(f"  {pair}: ratio {num(r['mean'])} ± {num(r['std'])} (min {num(r['min'])}, max "
                     f"{num(r['max'])}; reached in {r['n']}/{r['total']} seeds: {per_seed})")
    for variant, metrics in summary.get("spread", {}).items():
        for metric, s in metrics.items():
            lines.append(f"  {variant} {metric}: mean across-seed std {num(s['mean_std'])}, final range "
                         f"{num(s['final_range'])}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcmvs.experiments.studies", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study", choices=sorted(STUDIES))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", type=Path, default=None, help="default: outputs/studies/<study>")
    parser.add_argument("--steps", type=int, default=60, help="training steps per run (default 60)")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}")
    if len(set(args.seeds)) != len(args.seeds):
        parser.error(f"--seeds: repeated seed in {args.seeds}")
    out = args.out or Path("outputs") / "studies" / args.study
    try:
        summary = run_study(args.study, args.seeds, out, args.steps)
    except StudyError as err:
        print(f"gcmvs.experiments.studies: error: {err}", file=sys.stderr)
        return 1
    print(_report(summary))
    print(f"wrote {out / 'curves.csv'}, {out / 'summary.json'}, {out / (args.study + '.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
