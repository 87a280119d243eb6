"""``python -m gcmvs.test scenes=NAME ckpt_path=CKPT [overrides]``: depth maps of test scenes (Hydra).

``NAME`` is a preset of ``conf/scenes/`` (``dtu_test`` by default, ``tnt``, ``blendedmvs``, ``custom``,
``synthetic``). For every reference view of every scene it writes, under ``out_dir/{scene}/``, what fusion
reads: ``depth_est/``, ``confidence/``, ``cams/``, ``images/`` and ``pair.txt`` (:mod:`gcmvs.inference`, the
library this command line runs). Views already written are skipped (rerun to continue an interrupted run;
``overwrite=true`` redoes them); every file is written atomically. The checkpoint may be a ``gcmvs.train``
checkpoint, a converted one or the reference's released one; the cascade's test settings (planes,
depth-interval ratios) come from the config.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import hydra
from omegaconf import DictConfig, OmegaConf

from gcmvs.config import CONF_DIR, ConfigError, check_config, register_resolvers

if TYPE_CHECKING:
    from gcmvs.data.testsets import MVSTestDataset

log = logging.getLogger("gcmvs.test")
ROOT_KEYS = {
    "scenes",
    "cascade",
    "paths",
    "task_name",
    "ckpt_path",
    "out_dir",
    "device",
    "precision",
    "batch_size",
    "num_workers",
    "feature_cache_mb",
    "overwrite",
}

register_resolvers()


def _group_options(group: str) -> str:
    """The options of a config group as Hydra finds them (``--help`` lists this command's groups only)."""
    from hydra.core.global_hydra import GlobalHydra

    return ", ".join(GlobalHydra.instance().config_loader().get_group_options(group))


if not OmegaConf.has_resolver("gcmvs_group_options"):
    OmegaConf.register_new_resolver("gcmvs_group_options", _group_options)


def _scenes(node: DictConfig) -> MVSTestDataset:
    """The test scenes; a bad scene folder is the dataset's own one-line error, not Hydra's wrapper of it."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    try:
        return instantiate(node)
    except InstantiationException as err:
        raise (err.__cause__ or err) from None


def run(cfg: DictConfig) -> Path:
    """Infer the configured scenes with the configured checkpoint into ``out_dir``; returns that folder."""
    from gcmvs.inference import infer_checkpoint

    check_config(cfg, ROOT_KEYS)
    out = Path(cfg.out_dir)
    dataset = _scenes(cfg.scenes)
    infer_checkpoint(
        cfg.ckpt_path,
        dataset,
        out,
        dict(cfg.cascade),
        cfg.device,
        cfg.precision,
        cfg.batch_size,
        cfg.num_workers,
        cfg.overwrite,
        feature_cache_mb=cfg.feature_cache_mb,
    )
    log.info("depth maps in %s", out)
    return out


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="test")
def main(cfg: DictConfig) -> None:
    from gcmvs.data.errors import DatasetLayoutError, MVSFormatError

    try:
        run(cfg)
    except (ConfigError, DatasetLayoutError, MVSFormatError, FileNotFoundError, ValueError) as err:
        print(f"gcmvs.test: error: {err}", file=sys.stderr)
        raise SystemExit(1) from None


if __name__ == "__main__":
    main()
