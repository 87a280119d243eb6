"""Compatibility with the reference implementation (vkvats/GC-MVSNet): checkpoints, input/output format.

Its checkpoints are ``{'epoch', 'model': state_dict, 'optimizer'}`` (or a bare state dict, possibly with the
``module.`` prefix of a ``DataParallel`` wrapper). Each of our parameterised sub-networks says, through
``reference_keys()``, which reference key each of its own keys corresponds to, so the mapping is built from
the modules themselves and checked to be one-to-one.

Command line: ``python -m gcmvs.models.reference convert IN OUT [--force]`` writes a gcmvs checkpoint
``{"state_dict", "hparams", "format": "gcmvs"}``.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
from torch import Tensor

from gcmvs.atomic import atomic_path
from gcmvs.cli import HelpFormatter
from gcmvs.geometry import STAGES, projection_matrix
from gcmvs.models.gcmvsnet import GCMVSNet

__all__ = [
    "GCMVS_FORMAT",
    "forward_reference_format",
    "load_gcmvs_checkpoint",
    "load_reference_checkpoint",
    "reference_key_map",
    "save_gcmvs_checkpoint",
    "to_reference_state_dict",
]

GCMVS_FORMAT = "gcmvs"
_DATA_PARALLEL_PREFIX = "module."


def _submodule_prefixes(model: GCMVSNet) -> dict[str, tuple[object, str]]:
    """Our prefix -> (submodule, reference prefix)."""
    prefixes: dict[str, tuple[object, str]] = {
        "feature.": (model.feature, "feature."),
        "fmt.": (model.fmt, "FMT_with_pathway."),
        "view_weight_net.": (model.view_weight_net, "DepthNet.pixel_wise_net."),
    }
    for i, net in enumerate(model.cost_regularization):
        prefixes[f"cost_regularization.{i}."] = (net, f"cost_regularization.{i}.")
    return prefixes


def reference_key_map(model: GCMVSNet) -> dict[str, str]:
    """Every key of ``model.state_dict()`` -> the reference state-dict key; raises if it is not one-to-one."""
    mapping: dict[str, str] = {}
    for ours, (module, theirs) in _submodule_prefixes(model).items():
        mapping.update({ours + k: theirs + v for k, v in module.reference_keys().items()})
    own = set(model.state_dict())
    if set(mapping) != own:
        raise RuntimeError(
            f"reference_keys() do not cover the model's state dict: unmapped "
            f"{sorted(own - set(mapping))}, not in the model {sorted(set(mapping) - own)}"
        )
    if len(set(mapping.values())) != len(mapping):
        raise RuntimeError("reference_keys() map two of our keys to the same reference key")
    return mapping


def to_reference_state_dict(model: GCMVSNet) -> dict[str, Tensor]:
    """``model``'s state dict under the reference's key names (same tensors, detached)."""
    mapping = reference_key_map(model)
    return {mapping[k]: v.detach() for k, v in model.state_dict().items()}


def _read_state_dict(path: Path) -> dict[str, Tensor]:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several unrelated types for corrupt or foreign files
        raise ValueError(f"{path}: not a readable PyTorch checkpoint ({type(err).__name__}: {err})") from err
    if isinstance(obj, Mapping) and "model" in obj:
        obj = obj["model"]
    if not isinstance(obj, Mapping) or not obj or not all(isinstance(v, Tensor) for v in obj.values()):
        raise ValueError(f"{path}: expected {{'model': state_dict, ...}} or a state dict of tensors")
    if all(k.startswith(_DATA_PARALLEL_PREFIX) for k in obj):
        obj = {k[len(_DATA_PARALLEL_PREFIX) :]: v for k, v in obj.items()}
    return dict(obj)


def load_reference_checkpoint(
    path: str | os.PathLike,
    depth_interval_ratios: Sequence[float] = (2.0, 0.8, 0.4),
    ndepths: Sequence[int] = (48, 32, 8),
) -> GCMVSNet:
    """Build a :class:`GCMVSNet` with the weights of a reference checkpoint.

    Args:
        path: reference checkpoint (``{'epoch', 'model', 'optimizer'}`` or a bare state dict).
        depth_interval_ratios, ndepths: the cascade settings to run it with (they do not change the weights;
            the reference's DTU test script uses ratios (1.6, 0.7, 0.3)).

    Returns:
        the model on the CPU, in eval mode.

    Raises:
        FileNotFoundError / ValueError naming the file and the missing, unknown or mis-shaped keys.
    """
    path = Path(path)
    state = _read_state_dict(path)
    model = GCMVSNet(ndepths=ndepths, depth_interval_ratios=depth_interval_ratios)
    to_ours = {v: k for k, v in reference_key_map(model).items()}
    missing, unknown = sorted(set(to_ours) - set(state)), sorted(set(state) - set(to_ours))
    if missing or unknown:
        raise ValueError(
            f"{path}: state dict does not match the reference layout; "
            f"missing keys {missing}; unknown keys {unknown}"
        )
    own = model.state_dict()
    bad = [
        f"{k}: checkpoint {tuple(v.shape)} vs expected {tuple(own[to_ours[k]].shape)}"
        for k, v in state.items()
        if v.shape != own[to_ours[k]].shape
    ]
    if bad:
        raise ValueError(f"{path}: tensor shapes do not match: " + "; ".join(bad))
    model.load_state_dict({to_ours[k]: v for k, v in state.items()}, strict=True)
    return model.eval()


def forward_reference_format(
    model: GCMVSNet, imgs: Tensor, proj_matrices: Mapping[str, Tensor], depth_values: Tensor
) -> dict:
    """Run ``model`` on the reference's inputs and return the reference's output dict.

    Args:
        imgs: [B, V, 3, H, W].
        proj_matrices: ``{stage: [B, V, 2, 4, 4]}``, extrinsic at ``[..., 0, :, :]``, that stage's K at
            ``[..., 1, :3, :3]``.
        depth_values: [B, Ndepth].

    Returns:
        ``{stage: {"depth", "photometric_confidence", "prob_volume", "depth_values"}}`` plus the stage-3
        entries at the top level, as the reference returns them.
    """
    missing = [s for s in STAGES if s not in proj_matrices]
    if missing:
        raise KeyError(f"proj_matrices has no entry for {missing}")
    projs = [projection_matrix(proj_matrices[s][:, :, 1, :3, :3], proj_matrices[s][:, :, 0]) for s in STAGES]
    outputs = model.cascade(imgs, projs, depth_values)
    result: dict = {}
    for stage in STAGES:
        out = outputs[stage]
        result[stage] = {
            "depth": out["depth"],
            "photometric_confidence": out["confidence"],
            "prob_volume": out["prob_volume"],
            "depth_values": out["depth_values"],
        }
    result.update(result[STAGES[-1]])
    return result


def save_gcmvs_checkpoint(model: GCMVSNet, path: str | os.PathLike, force: bool = False) -> None:
    """Atomically write ``{"state_dict", "hparams", "format": "gcmvs"}``; an existing file needs ``force``."""
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"{path}: exists (pass force=True / --force to overwrite)")
    payload = {"state_dict": model.state_dict(), "hparams": dict(model.hparams), "format": GCMVS_FORMAT}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_gcmvs_checkpoint(path: str | os.PathLike) -> GCMVSNet:
    """Rebuild the :class:`GCMVSNet` saved by :func:`save_gcmvs_checkpoint` (CPU, eval mode)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    obj = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(obj, Mapping) or obj.get("format") != GCMVS_FORMAT:
        raise ValueError(f"{path}: not a gcmvs checkpoint (no format={GCMVS_FORMAT!r} entry)")
    model = GCMVSNet(**obj["hparams"])
    model.load_state_dict(obj["state_dict"], strict=True)
    return model.eval()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m gcmvs.models.reference",
        description="Reference GC-MVSNet checkpoint tools.",
        formatter_class=HelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    conv = sub.add_parser(
        "convert",
        help="convert a reference checkpoint into a gcmvs checkpoint",
        formatter_class=HelpFormatter,
    )
    conv.add_argument("input", type=Path, help="reference checkpoint ({'epoch', 'model', 'optimizer'})")
    conv.add_argument("output", type=Path, help="gcmvs checkpoint to write")
    conv.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    conv.add_argument(
        "--ndepths",
        type=int,
        nargs=3,
        default=(48, 32, 8),
        metavar="N",
        help="planes per stage the converted model runs with (the weights do not depend on them)",
    )
    conv.add_argument(
        "--depth-interval-ratios",
        type=float,
        nargs=3,
        default=(2.0, 0.8, 0.4),
        metavar="R",
        help="depth-interval ratio per stage the converted model runs with (the reference's "
        "DTU test script uses 1.6 0.7 0.3)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        if args.output.exists() and not args.force:
            raise FileExistsError(f"{args.output}: exists (pass --force to overwrite)")
        model = load_reference_checkpoint(args.input, args.depth_interval_ratios, args.ndepths)
        save_gcmvs_checkpoint(model, args.output, force=args.force)
    except (OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(f"wrote {args.output} ({sum(p.numel() for p in model.parameters()):,} parameters)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
