"""``python -m gcmvs.experiments.job [-m] +protocol=NAME [train overrides]``: one job of a paper table.

A job trains exactly as ``python -m gcmvs.train`` does (same config, same run folder, ``metrics.json``), then
in the same process — so inside the same SLURM job with ``hydra/launcher=submitit_slurm`` — evaluates as
``protocol`` says (``conf/protocol/``): depth maps of the test scenes (``gcmvs.test``), fusion (the
configured method and settings), and the benchmark's scores, written last into ``eval.json`` in the job
folder::

    {"status": "ok" | "failed", "benchmark": "dtu", "metrics": {"acc": ..., "epoch": ...},
     "scenes": [per-scene scores], "checkpoint": ..., "fusion": {...}, "epoch_selection": "test",
     "epochs": [{"epoch": 1, "acc": ...}, ...], "synthetic": false, "overrides": [...], "error": ...}

DTU (the paper's "Opt. Epoch"): every epoch's checkpoint (``checkpoints/epochNNN.ckpt``) is scored through
the point-cloud pipeline and the best epoch by overall is reported, with its 1-based number as ``epoch``.
``protocol.epoch_selection`` says on which scans: ``test`` (what the paper did) scores every epoch on the
test scans and reports the best; ``val`` scores every epoch on ``protocol.val_scenes`` and then only the
chosen one on the test scans (a clean protocol). Each epoch's score goes to ``eval/epochs/epochNNN.json``
(atomically), so a killed job re-scores only the epochs it has not scored; an epoch's depth maps are removed
once it is scored, its fused clouds once a better epoch is known (the best epoch's stay in its folder).
Other benchmarks test ``best.ckpt``.

With ``protocol.ckpt_path=CKPT`` nothing is trained: that checkpoint (a gcmvs one, a converted one or the
reference's released one) is scored once. A job whose ``eval.json`` is ok is not redone, and a finished
training is not repeated, so a rerun or a requeue continues where it stopped. Intermediate files go to
``eval/`` (``depth/``, ``fused/`` or ``submission/``, the score tables; ``epochs/``).
"""

from __future__ import annotations

import logging
import math
import shutil
import sys
import traceback
from collections.abc import Callable
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import InterpolationResolutionError

from gcmvs.atomic import write_json
from gcmvs.config import CONF_DIR, ConfigError, register_resolvers
from gcmvs.experiments.collect import EVAL_RECORD
from gcmvs.runs import BEST_CHECKPOINT, CHECKPOINTS, is_finished, read_record

__all__ = [
    "EPOCH_SELECTIONS",
    "EVAL_RECORD",
    "best_epoch",
    "epoch_checkpoints",
    "main",
    "run_job",
    "score_epochs",
]

log = logging.getLogger("gcmvs.experiments.job")
TNT_GROUPS = ("intermediate", "advanced")
EPOCH_SELECTIONS = ("test", "val")
DTU_KEYS = ("acc", "comp", "overall")

register_resolvers()


def _protocol(cfg: DictConfig) -> dict:
    """The job's ``protocol`` settings, resolved now, so that a missing test root fails before training."""
    if "protocol" not in cfg:
        raise ConfigError("no evaluation protocol: pass +protocol=dtu|blendedmvs|tnt (conf/protocol/)")
    try:
        return OmegaConf.to_container(cfg.protocol, resolve=True)
    except InterpolationResolutionError as err:
        cause = err.__cause__ or err.__context__
        raise (cause if isinstance(cause, ConfigError) else ConfigError(f"protocol: {err}")) from None


def _write_record(job_dir: Path, record: dict) -> None:
    write_json(job_dir / EVAL_RECORD, record)


def _train(cfg: DictConfig, job_dir: Path) -> Path:
    """Train as ``gcmvs.train`` (unless this folder's training already finished); returns ``best.ckpt``."""
    from gcmvs.train import run

    if not is_finished(job_dir):
        run(OmegaConf.masked_copy(cfg, [k for k in cfg if k != "protocol"]))
    best = job_dir / BEST_CHECKPOINT
    if not best.is_file():
        raise FileNotFoundError(f"{best}: the training left no best checkpoint (monitor {cfg.monitor})")
    return best


def _list(values) -> str:
    return "[" + ",".join(str(v) for v in values) + "]"


def epoch_checkpoints(folder: Path) -> list[Path]:
    """``folder/epochNNN.ckpt`` of every epoch of a finished training, in epoch order (0-based NNN).

    Raises:
        FileNotFoundError: there is none, or one of the epochs lacks its checkpoint.
    """
    found = sorted(p for p in folder.glob("epoch[0-9][0-9][0-9].ckpt"))
    if not found:
        raise FileNotFoundError(
            f"{folder}: no epochNNN.ckpt (the training saves one per epoch: callbacks.epochs)"
        )
    expected = [folder / f"epoch{e:03d}.ckpt" for e in range(len(found))]
    if found != expected:
        missing = next(p for p in expected if p not in found)
        raise FileNotFoundError(f"{missing}: missing, but later epochs have a checkpoint")
    return found


def score_epochs(
    ckpts: list[Path],
    folder: Path,
    score: Callable[[Path, Path], dict],
    after: Callable[[list[dict]], None] | None = None,
) -> list[dict]:
    """``score(ckpt, work_dir)`` of each checkpoint, kept in ``folder/{ckpt stem}.json`` (written atomically);
    an epoch with that file is read, not scored again. ``score`` returns ``{"metrics": ..., "scenes": ...}``
    (NaN metrics when an early epoch fuses no point: :mod:`gcmvs.reconstruct`) or raises ``ValueError``
    (e.g. a depth map it cannot read), recorded as a failed epoch. ``after`` is
    called with the records so far after each epoch.

    Returns:
        one record per checkpoint: ``{"epoch": 1-based, "checkpoint", "status": ok | failed, "metrics",
        "scenes" | "error"}``.
    """
    from tqdm import tqdm

    records = []
    for ckpt in tqdm(ckpts, desc="scoring epochs", unit="epoch", disable=len(ckpts) < 2):
        path = folder / f"{ckpt.stem}.json"
        record = read_record(path)
        if record.get("status") not in ("ok", "failed"):
            record = {"epoch": int(ckpt.stem.removeprefix("epoch")) + 1, "checkpoint": str(ckpt)}
            try:
                record.update(status="ok", **score(ckpt, folder / ckpt.stem))
            except ValueError as err:
                record.update(status="failed", metrics=None, error=str(err).strip().splitlines()[-1])
                log.warning("epoch %d: %s", record["epoch"], record["error"])
            write_json(path, record)
        records.append(record)
        if after is not None:
            after(records)
    return records


def best_epoch(records: list[dict], key: str = "overall") -> dict:
    """The record of :func:`score_epochs` with the lowest finite ``metrics[key]`` (the earliest of equals).

    Raises:
        ValueError: no epoch was scored.
    """
    scored = [r for r in records if r["status"] == "ok" and math.isfinite(r["metrics"][key])]
    if not scored:
        why = f"{key} not finite (a scan fused no point)"
        errors = "; ".join(f"epoch {r['epoch']}: {r.get('error') or why}" for r in records)
        raise ValueError(f"no epoch could be scored ({errors})")
    return min(scored, key=lambda r: (r["metrics"][key], r["epoch"]))


def _depth_maps(ev: dict, root: Path, ckpt: Path, out: Path, scenes: list[str] | None = None) -> DictConfig:
    """``gcmvs.test`` with ``ckpt`` into ``out`` (the preset's scenes, or ``scenes``); returns its config."""
    from hydra import compose

    from gcmvs.test import run

    overrides = [f"scenes={ev['scenes']}", f"scenes.root={root}", f"ckpt_path={ckpt}", f"out_dir={out}"]
    if ev["depth_interval_ratios"] is not None:
        overrides.append(f"cascade.depth_interval_ratios={_list(ev['depth_interval_ratios'])}")
    overrides += ev["test_overrides"]
    if scenes is not None:
        overrides.append(f"scenes.scenes={_list(scenes)}")
    test_cfg = compose("test", overrides=overrides)
    run(test_cfg)
    return test_cfg


def _score_dtu(ev: dict, test_cfg: DictConfig, depth: Path, gt_root: Path, out: Path) -> tuple[dict, list]:
    """Fuse every scan of ``depth`` into ``out/fused`` and score it
    (:func:`gcmvs.reconstruct.reconstruct_dtu`: a scan without fused points scores NaN, and so do the means);
    returns the means and per-scan rows."""
    from gcmvs.evaluation import mean_scores, write_scores_csv, write_scores_markdown
    from gcmvs.reconstruct import reconstruct_dtu

    scans = [int(scene.removeprefix("scan")) for scene in test_cfg.scenes.scenes]
    rows = reconstruct_dtu(depth, scans, gt_root, out / "fused", ev["fusion"])
    write_scores_csv(rows, out / "dtu_scores.csv")
    write_scores_markdown(rows, out / "dtu_scores.md")
    mean = mean_scores(rows)
    return {k: mean[k] for k in DTU_KEYS}, rows


def _dtu_checkpoint(
    ev: dict, root: Path, gt_root: Path, ckpt: Path, out: Path, scenes: list[str] | None = None
) -> dict:
    """Depth maps, fusion and DTU scores of one checkpoint into ``out``; the depth maps are removed after."""
    test_cfg = _depth_maps(ev, root, ckpt, out / "depth", scenes)
    metrics, rows = _score_dtu(ev, test_cfg, out / "depth", gt_root, out)
    shutil.rmtree(out / "depth")
    return {"metrics": metrics, "scenes": rows}


def _keep_best_clouds(folder: Path, records: list[dict]) -> None:
    """Remove the fused clouds of every scored epoch but the best so far (gigabytes per epoch on DTU)."""
    try:
        best = best_epoch(records)
    except ValueError:  # nothing scored yet
        return
    for r in records:
        if r is not best:
            shutil.rmtree(folder / Path(r["checkpoint"]).stem / "fused", ignore_errors=True)


def _select_dtu_epoch(ev: dict, root: Path, gt_root: Path, job_dir: Path) -> tuple[dict, list[dict]]:
    """Score the epochs of ``job_dir``'s training (:func:`score_epochs`) on the scans of
    ``protocol.epoch_selection``; returns the chosen epoch's test record and every epoch's record."""
    selection = ev["epoch_selection"]
    if selection not in EPOCH_SELECTIONS:
        raise ConfigError(f"protocol.epoch_selection={selection}: expected test or val")
    ckpts = epoch_checkpoints(job_dir / CHECKPOINTS)
    out = job_dir / "eval"
    if selection == "test":
        folder, val_root, scenes = out / "epochs", root, None
    else:  # a generated (tiny) set holds its validation scans beside the test ones
        folder, scenes = out / "epochs_val", list(ev["val_scenes"])
        val_root = Path(ev["val_scenes_root"] or root)
    records = score_epochs(
        ckpts,
        folder,
        lambda c, o: _dtu_checkpoint(ev, val_root, gt_root, c, o, scenes),
        after=lambda done: _keep_best_clouds(folder, done),
    )
    best = best_epoch(records)
    if selection == "test":
        return best, records
    chosen = {
        "epoch": best["epoch"],
        "checkpoint": best["checkpoint"],
        **_dtu_checkpoint(ev, root, gt_root, Path(best["checkpoint"]), out),
    }
    return chosen, records


def _score_blendedmvs(depth: Path, root: Path, out: Path) -> tuple[dict, list]:
    """The BlendedMVS scores of the depth maps of the validation scenes, also written to ``out``."""
    from gcmvs.evaluation.blendedmvs import score_blendedmvs, write_blendedmvs_scores

    scores = score_blendedmvs(depth, root)
    write_blendedmvs_scores(scores, out)
    return (
        {
            "epe": scores["epe_intervals"],
            "e1": scores["e1_pct_above_1_interval"],
            "e3": scores["e3_pct_above_3_intervals"],
        },
        [scores],
    )


def _synthetic_tnt_gt(spec: dict) -> dict[str, object]:
    """``{scene name: [P, 3] surface points}`` of a generated Tanks-and-Temples-layout set (5 mm apart)."""
    import numpy as np

    from gcmvs.data.synthetic import synthetic_scene
    from gcmvs.data.synthetic.layouts import scene_name
    from gcmvs.data.synthetic.scene import sample_surface

    gt = {}
    for index in range(spec["scenes"]):
        scene, _ = synthetic_scene("tnt", spec["seed"], index, spec["views"], spec["height"], spec["width"])
        rng = np.random.default_rng(index)
        gt["/".join(scene_name("tnt", spec["seed"], index))] = sample_surface(
            scene, rng, spacing_mm=5.0, ground_radius_mm=200.0
        )
    return gt


def _score_tnt(ev: dict, test_cfg: DictConfig, depth: Path, out: Path) -> tuple[dict, list]:
    """Dynamic fusion and the leaderboard submission of every scene; F-scores only where a ground truth is
    known (the generated sets of the tiny variant): the real intermediate / advanced scenes have none."""
    import numpy as np

    from gcmvs.data.io import read_cam
    from gcmvs.evaluation.tnt import evaluate_tnt, write_log
    from gcmvs.fusion import fuse_scene

    gt = _synthetic_tnt_gt(ev["synthetic"]) if ev["synthetic"] else {}
    metrics, rows = {}, []
    for scene in test_cfg.scenes.scenes:
        name = Path(scene).name
        cloud = fuse_scene(depth / scene, progress=False, **ev["fusion"])
        cloud.write(out / "submission" / f"{name}.ply")
        cams = sorted((depth / scene / "cams").glob("*_cam.txt"))
        write_log(out / "submission" / f"{name}.log", [read_cam(p).extrinsic for p in cams])
        row = {"scene": scene, "n_points": len(cloud.points)}
        if scene in gt and len(cloud.points):
            row.update(evaluate_tnt(cloud.points, gt[scene], ev["tau"]))
            metrics[name] = 100.0 * row["fscore"]
        rows.append(row)
    for group in TNT_GROUPS:
        scores = [metrics.get(Path(s).name) for s in test_cfg.scenes.scenes if s.startswith(group + "/")]
        if scores and None not in scores:
            metrics[f"{group}_mean"] = float(np.mean(scores))
    return metrics, rows


def run_job(cfg: DictConfig, job_dir: Path) -> dict:
    """Train (unless ``protocol.ckpt_path``), evaluate, write ``eval.json``; returns that record."""
    from lightning.fabric.utilities.rank_zero import rank_zero_only

    from gcmvs.data.cache import ensure_synthetic

    ev = _protocol(cfg)
    done = read_record(job_dir / EVAL_RECORD)
    if done.get("status") == "ok":
        log.info("%s: already evaluated (%s); nothing to do", job_dir, EVAL_RECORD)
        return done
    root, gt_root = ev["scenes_root"], ev["gt_root"]
    if ev["synthetic"]:
        root = gt_root = ensure_synthetic(cfg.paths.cache_dir, **ev["synthetic"])
    ckpt = Path(ev["ckpt_path"]) if ev["ckpt_path"] else _train(cfg, job_dir)
    if not ckpt.is_file():
        raise FileNotFoundError(f"protocol.ckpt_path={ckpt}: no such checkpoint file")
    if rank_zero_only.rank != 0:  # a multi-task (DDP) SLURM job: one task evaluates
        return {}

    out = job_dir / "eval"
    extra = {}
    if ev["benchmark"] == "dtu" and not ev["ckpt_path"]:
        chosen, epochs = _select_dtu_epoch(ev, Path(root), Path(gt_root), job_dir)
        metrics, scenes, ckpt = (
            {**chosen["metrics"], "epoch": chosen["epoch"]},
            chosen["scenes"],
            Path(chosen["checkpoint"]),
        )
        extra = {
            "epoch_selection": ev["epoch_selection"],
            "epochs": [{"epoch": r["epoch"], **(r["metrics"] or {"error": r.get("error")})} for r in epochs],
        }
    elif ev["benchmark"] == "dtu":
        scored = _dtu_checkpoint(ev, Path(root), Path(gt_root), ckpt, out)
        metrics, scenes = scored["metrics"], scored["scenes"]
    else:
        test_cfg = _depth_maps(ev, Path(root), ckpt, out / "depth")
        if ev["benchmark"] == "blendedmvs":
            metrics, scenes = _score_blendedmvs(out / "depth", Path(root), out)
        elif ev["benchmark"] == "tnt":
            metrics, scenes = _score_tnt(ev, test_cfg, out / "depth", out)
        else:
            raise ConfigError(f"protocol.benchmark={ev['benchmark']}: expected dtu, blendedmvs or tnt")
    record = {
        "status": "ok",
        "benchmark": ev["benchmark"],
        "metrics": metrics,
        "scenes": scenes,
        "checkpoint": str(ckpt),
        "fusion": ev["fusion"],
        "synthetic": bool(ev["synthetic"]),
        "overrides": list(HydraConfig.get().overrides.task),
        **extra,
    }
    _write_record(job_dir, record)
    log.info("%s: %s", EVAL_RECORD, ", ".join(f"{k} {v:.4g}" for k, v in metrics.items()))
    return record


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="train")
def main(cfg: DictConfig) -> None:
    job_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        run_job(cfg, job_dir)
    except Exception as err:
        shown = err.__cause__ if isinstance(err, InstantiationException) and err.__cause__ else err
        message = str(shown).strip().splitlines()[-1] if str(shown).strip() else type(shown).__name__
        job_dir.mkdir(parents=True, exist_ok=True)
        (job_dir / "error.log").write_text("".join(traceback.format_exception(err)))
        _write_record(
            job_dir,
            {
                "status": "failed",
                "error": f"{type(shown).__name__}: {message}",
                "overrides": list(HydraConfig.get().overrides.task),
            },
        )
        print(
            f"gcmvs.experiments.job: error: {message}\n  (traceback in {job_dir / 'error.log'})",
            file=sys.stderr,
        )
        if HydraConfig.get().mode != RunMode.MULTIRUN:
            raise SystemExit(1) from None
        # in a sweep the job is recorded as failed (eval.json) and the sweep goes on: `gcmvs.experiments run`
        # exits 1 when a job is not ok (raising here would only add Hydra's traceback of this same line)


if __name__ == "__main__":
    main()
