"""``python -m gcmvs.experiments.job [-m] +evaluation=NAME [train overrides]``: one job of a paper table.

A job trains exactly as ``python -m gcmvs.train`` does (same config, same run folder, ``metrics.json``), then
in the same process — so inside the same SLURM job with ``hydra/launcher=submitit_slurm`` — evaluates its
``checkpoints/best.ckpt`` as ``evaluation`` says (``conf/evaluation/``): depth maps of the test scenes
(``gcmvs.test``), fusion, and the benchmark's scores, written last into ``eval.json`` in the job folder::

    {"status": "ok" | "failed", "benchmark": "dtu", "metrics": {"acc": ..., "epoch": ...},
     "scenes": [per-scene scores], "checkpoint": ..., "synthetic": false, "overrides": [...], "error": ...}

With ``evaluation.ckpt_path=CKPT`` nothing is trained (test-time sweeps). A job whose ``eval.json`` is ok
is not redone, and a finished training is not repeated, so a rerun or a requeue continues where it stopped.
Intermediate files go to ``eval/`` (``depth/``, ``fused/`` or ``submission/``, the score tables).
"""

from __future__ import annotations

import json
import logging
import sys
import traceback
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import InterpolationResolutionError

from gcmvs.config import ConfigError, register_resolvers
from gcmvs.data.io import atomic_write
from gcmvs.experiments.collect import EVAL_RECORD

__all__ = ["EVAL_RECORD", "main", "run_job"]

log = logging.getLogger("gcmvs.experiments.job")
CONF_DIR = str(Path(__file__).resolve().parents[3] / "conf")
TNT_GROUPS = ("intermediate", "advanced")

register_resolvers()


def _evaluation(cfg: DictConfig) -> dict:
    """The job's ``evaluation`` settings, resolved now, so that a missing test root fails before training."""
    if "evaluation" not in cfg:
        raise ConfigError("no evaluation settings: pass +evaluation=dtu|blendedmvs|tnt (conf/evaluation/)")
    try:
        return OmegaConf.to_container(cfg.evaluation, resolve=True)
    except InterpolationResolutionError as err:
        cause = err.__cause__ or err.__context__
        raise (cause if isinstance(cause, ConfigError) else ConfigError(f"evaluation: {err}")) from None


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _write_record(job_dir: Path, record: dict) -> None:
    atomic_write(job_dir / EVAL_RECORD, (json.dumps(record, indent=2, sort_keys=True) + "\n").encode())


def _train(cfg: DictConfig, job_dir: Path) -> Path:
    """Train as ``gcmvs.train`` (unless this folder's training already finished); returns ``best.ckpt``."""
    from gcmvs.train import run

    if _read_json(job_dir / "metrics.json").get("status") != "finished":
        run(OmegaConf.masked_copy(cfg, [k for k in cfg if k != "evaluation"]))
    best = job_dir / "checkpoints" / "best.ckpt"
    if not best.is_file():
        raise FileNotFoundError(f"{best}: the training left no best checkpoint (monitor {cfg.monitor})")
    return best


def _list(values) -> str:
    return "[" + ",".join(str(v) for v in values) + "]"


def _depth_maps(ev: dict, root: Path, ckpt: Path, out: Path) -> DictConfig:
    """``gcmvs.test`` with the job's checkpoint into ``out``; returns the test config it ran."""
    from hydra import compose

    from gcmvs.test import run

    overrides = [f"scenes={ev['scenes']}", f"scenes.root={root}", f"ckpt_path={ckpt}", f"out_dir={out}"]
    if ev["depth_interval_ratios"] is not None:
        overrides.append(f"cascade.depth_interval_ratios={_list(ev['depth_interval_ratios'])}")
    test_cfg = compose("test", overrides=[*overrides, *ev["test_overrides"]])
    run(test_cfg)
    return test_cfg


def _score_dtu(ev: dict, test_cfg: DictConfig, depth: Path, gt_root: Path, out: Path) -> tuple[dict, list]:
    from gcmvs.evaluation import evaluate_dtu_scans, mean_scores, write_scores_csv, write_scores_markdown
    from gcmvs.fusion import fuse_scene, ply_name

    paths = {}
    for scene in test_cfg.scenes.scenes:
        cloud = fuse_scene(depth / scene, progress=False, **ev["fusion"])
        if len(cloud.points) == 0:
            raise ValueError(f"{depth / scene}: no point passed the fusion checks ({ev['fusion']})")
        paths[int(scene.removeprefix("scan"))] = out / "fused" / ply_name(scene)
        cloud.write(paths[int(scene.removeprefix("scan"))])
    rows = evaluate_dtu_scans(paths, gt_root)
    write_scores_csv(rows, out / "dtu_scores.csv")
    write_scores_markdown(rows, out / "dtu_scores.md")
    mean = mean_scores(rows)
    return {k: mean[k] for k in ("acc", "comp", "overall")}, rows


def _score_blendedmvs(depth: Path, root: Path, out: Path) -> tuple[dict, list]:
    from gcmvs.evaluate import main as evaluate

    try:
        evaluate(["blendedmvs", "--pred", str(depth), "--root", str(root), "--out", str(out)])
    except SystemExit as err:
        raise ValueError("python -m gcmvs.evaluate blendedmvs failed (its error is printed above)") from err
    scores = _read_json(out / "blendedmvs_scores.json")
    return ({"epe": scores["epe_intervals"], "e1": scores["e1_pct_above_1_interval"],
             "e3": scores["e3_pct_above_3_intervals"]}, [scores])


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
        gt["/".join(scene_name("tnt", spec["seed"], index))] = sample_surface(scene, rng, spacing_mm=5.0,
                                                                               ground_radius_mm=200.0)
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
    """Train (unless ``evaluation.ckpt_path``), evaluate, write ``eval.json``; returns that record."""
    from lightning.fabric.utilities.rank_zero import rank_zero_only

    from gcmvs.data.cache import ensure_synthetic

    ev = _evaluation(cfg)
    done = _read_json(job_dir / EVAL_RECORD)
    if done.get("status") == "ok":
        log.info("%s: already evaluated (%s); nothing to do", job_dir, EVAL_RECORD)
        return done
    root, gt_root = ev["scenes_root"], ev["gt_root"]
    if ev["synthetic"]:
        root = gt_root = ensure_synthetic(cfg.paths.cache_dir, **ev["synthetic"])
    ckpt = Path(ev["ckpt_path"]) if ev["ckpt_path"] else _train(cfg, job_dir)
    if not ckpt.is_file():
        raise FileNotFoundError(f"evaluation.ckpt_path={ckpt}: no such checkpoint file")
    if rank_zero_only.rank != 0:  # a multi-task (DDP) SLURM job: one task evaluates
        return {}

    out = job_dir / "eval"
    test_cfg = _depth_maps(ev, Path(root), ckpt, out / "depth")
    if ev["benchmark"] == "dtu":
        metrics, scenes = _score_dtu(ev, test_cfg, out / "depth", Path(gt_root), out)
    elif ev["benchmark"] == "blendedmvs":
        metrics, scenes = _score_blendedmvs(out / "depth", Path(root), out)
    elif ev["benchmark"] == "tnt":
        metrics, scenes = _score_tnt(ev, test_cfg, out / "depth", out)
    else:
        raise ConfigError(f"evaluation.benchmark={ev['benchmark']}: expected dtu, blendedmvs or tnt")
    best = _read_json(job_dir / "metrics.json").get("best") or {}
    if not ev["ckpt_path"] and best.get("epoch") is not None:
        metrics["epoch"] = best["epoch"] + 1  # 1-based, as the paper counts epochs
    record = {"status": "ok", "benchmark": ev["benchmark"], "metrics": metrics, "scenes": scenes,
              "checkpoint": str(ckpt), "synthetic": bool(ev["synthetic"]),
              "overrides": list(HydraConfig.get().overrides.task)}
    _write_record(job_dir, record)
    log.info("%s: %s", EVAL_RECORD, ", ".join(f"{k} {v:.4g}" for k, v in metrics.items()))
    return record


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="train")
def main(cfg: DictConfig) -> None:
    job_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        run_job(cfg, job_dir)
    except Exception as err:
        message = str(err).strip().splitlines()[-1] if str(err).strip() else type(err).__name__
        job_dir.mkdir(parents=True, exist_ok=True)
        (job_dir / "error.log").write_text("".join(traceback.format_exception(err)))
        _write_record(job_dir, {"status": "failed", "error": f"{type(err).__name__}: {message}",
                                "overrides": list(HydraConfig.get().overrides.task)})
        print(f"gcmvs.experiments.job: error: {message}\n  (traceback in {job_dir / 'error.log'})",
              file=sys.stderr)
        if HydraConfig.get().mode != RunMode.MULTIRUN:
            raise SystemExit(1) from None
        # in a sweep the job is recorded as failed (eval.json) and the sweep goes on: `gcmvs.experiments run`
        # exits 1 when a job is not ok (raising here would only add Hydra's traceback of this same line)


if __name__ == "__main__":
    main()
