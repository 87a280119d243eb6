"""Weights from any checkpoint gcmvs meets: its own training checkpoints, converted ones, the reference's.

Plain PyTorch: reading a Lightning checkpoint needs no Lightning (it is a pickled dict), so inference and
fine-tuning load weights without importing the training stack.

=========================  ====================================================================
format                     recognised by
=========================  ====================================================================
Lightning (``gcmvs.train``)  ``"state_dict"`` with ``model.*`` keys (+ ``"gcmvs"`` model class/hparams)
gcmvs (converter)          ``"format": "gcmvs"`` (``python -m gcmvs.models.reference convert``)
reference GC-MVSNet        ``{"model": state_dict, ...}`` or a bare state dict in the reference layout
=========================  ====================================================================
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import Tensor, nn

from gcmvs.models.reference import GCMVS_FORMAT, load_gcmvs_checkpoint, load_reference_checkpoint

__all__ = ["load_model", "load_weights"]

_PREFIX = "model."


def _read(path: Path) -> Mapping:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # corrupt or foreign files raise many unrelated types
        raise ValueError(f"{path}: not a readable PyTorch checkpoint ({type(err).__name__}: {err})") from err


def _lightning_state(obj: Mapping) -> dict[str, Tensor] | None:
    state = obj.get("state_dict") if isinstance(obj, Mapping) and "pytorch-lightning_version" in obj else None
    if state is None:
        return None
    return {k.removeprefix(_PREFIX): v for k, v in state.items() if k.startswith(_PREFIX)}


def load_weights(model: nn.Module, path: str | os.PathLike) -> nn.Module:
    """Load the network weights of the checkpoint at ``path`` into ``model`` (strict: every key must match).

    Raises:
        FileNotFoundError / ValueError naming the file and the mismatching keys.
    """
    path = Path(path)
    obj = _read(path)
    state = _lightning_state(obj)
    if state is None and isinstance(obj, Mapping) and obj.get("format") == GCMVS_FORMAT:
        state = obj["state_dict"]
    if state is None:  # the reference layout; only GC-MVSNet has one
        ref = load_reference_checkpoint(path, model.depth_interval_ratios, model.ndepths)
        state = ref.state_dict()
    missing = sorted(set(model.state_dict()) - set(state))
    unknown = sorted(set(state) - set(model.state_dict()))
    if missing or unknown:
        raise ValueError(
            f"{path}: its weights do not fit {type(model).__name__} (is it another network or "
            f"other model settings?); missing keys {missing[:8]}, unknown keys {unknown[:8]}"
        )
    bad = [
        f"{k}: {tuple(v.shape)} vs {tuple(model.state_dict()[k].shape)}"
        for k, v in state.items()
        if v.shape != model.state_dict()[k].shape
    ]
    if bad:
        raise ValueError(f"{path}: tensor shapes do not fit {type(model).__name__}: " + "; ".join(bad[:8]))
    model.load_state_dict(state, strict=True)
    return model


def load_model(path: str | os.PathLike) -> nn.Module:
    """Rebuild the network stored in a checkpoint of any of the three formats (CPU, eval mode)."""
    path = Path(path)
    obj = _read(path)
    state = _lightning_state(obj)
    if state is not None:
        info = obj.get("gcmvs")
        if not info:
            raise ValueError(f"{path}: a Lightning checkpoint without gcmvs model information")
        module_name, _, cls_name = info["model_class"].rpartition(".")
        model = getattr(importlib.import_module(module_name), cls_name)(**info["model_hparams"])
        model.load_state_dict(state, strict=True)
        return model.eval()
    if isinstance(obj, Mapping) and obj.get("format") == GCMVS_FORMAT:
        return load_gcmvs_checkpoint(path)
    return load_reference_checkpoint(path)
