"""Checks on composed configs, so that a typo fails before training instead of being silently ignored.

Every ``_target_`` node is checked against the signature of what it builds (an unknown key is an error, not
an ignored keyword), the root against the keys ``conf/train.yaml`` defines, and mandatory values (``???``)
are named by their full key.

:data:`CONF_DIR` is the one place that says where the configs are (and :data:`PAPER_TABLES` where the paper
tables are): the top-level ``conf/`` of a checkout (``PYTHONPATH=src`` or an editable install: the files users
edit), or the copy a built wheel ships as ``gcmvs/conf`` (``setup.py`` maps ``conf/`` there). A user's own
config folder is added on the command line with ``hydra.searchpath=[file:///path/to/my_conf]``.
"""

from __future__ import annotations

import inspect
import secrets
from collections.abc import Iterator
from pathlib import Path

from hydra.utils import get_object
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import InterpolationResolutionError

__all__ = ["CONF_DIR", "PAPER_TABLES", "ConfigError", "check_config", "register_resolvers", "target_nodes"]


def _shipped(packaged: str, checkout: str) -> Path:
    """A wheel's copy of a top-level file of the repository (``gcmvs/PACKAGED``), else the checkout's own."""
    package = Path(__file__).resolve().parent
    copy = package / packaged
    return copy if copy.exists() else package.parents[1] / checkout


CONF_DIR = _shipped("conf", "conf")
PAPER_TABLES = _shipped("experiments/paper/paper_tables.yaml", "experiments/paper_tables.yaml")


class ConfigError(ValueError):
    """A composed config cannot run; the message names the key and what is wrong."""


def _required(key: str, what: str) -> None:
    raise ConfigError(f"{key} is required here: pass {key}=... ({what})")


def register_resolvers() -> None:
    """``${gcmvs_uid:}``: a random id, fixed per composed config (Hydra copies resolver caches to sweep jobs),
    so that two runs started in the same microsecond still get different folders.

    ``${required:KEY,WHAT}``: an experiment's mandatory value. (A ``???`` in an experiment does not work: it
    does not replace the root's default when the configs are merged.)"""
    if not OmegaConf.has_resolver("gcmvs_uid"):
        OmegaConf.register_new_resolver("gcmvs_uid", lambda: secrets.token_hex(3), use_cache=True)
    if not OmegaConf.has_resolver("required"):
        OmegaConf.register_new_resolver("required", _required)


def target_nodes(node, key: str = "") -> Iterator[tuple[str, DictConfig]]:
    """``(full key, node)`` of every mapping with a ``_target_`` below ``node`` (``node`` included)."""
    if isinstance(node, DictConfig):
        if "_target_" in node:
            yield key, node
        for k in node.keys():
            if k == "_target_":
                continue
            child = node._get_node(k)
            if OmegaConf.is_interpolation(node, k):
                continue  # checked where it is defined (e.g. loss.penalty: ${gc})
            yield from target_nodes(child, f"{key}.{k}" if key else str(k))
    elif isinstance(node, ListConfig):
        for i, child in enumerate(node):
            yield from target_nodes(child, f"{key}[{i}]")


def _accepted_keys(obj) -> set[str] | None:
    """Keyword names ``obj`` accepts, or None when it forwards ``**kwargs`` somewhere we cannot see.

    A gcmvs class that takes ``**kwargs`` hands them to its gcmvs base classes: their names count too."""
    owners = (
        [c for c in inspect.getmro(obj) if c.__module__.startswith("gcmvs.")] if inspect.isclass(obj) else []
    )
    signatures = [inspect.signature(c.__init__) for c in owners] if owners else [inspect.signature(obj)]
    names: set[str] = set()
    for sig in signatures:
        names |= {
            n
            for n, p in sig.parameters.items()
            if p.kind not in (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
        }
    forwards = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in signatures[-1].parameters.values())
    return None if forwards else names - {"self"}


def _check_target(key: str, node: DictConfig) -> None:
    target = node._target_
    try:
        obj = get_object(target)
    except Exception as err:
        raise ConfigError(f"{key}._target_: cannot import {target!r} ({err})") from None
    try:
        allowed = _accepted_keys(obj)
    except (TypeError, ValueError):
        return
    if allowed is None:
        return  # forwards extra keywords (e.g. WandbLogger -> wandb.init)
    unknown = sorted(k for k in node.keys() if not str(k).startswith("_") and k not in allowed)
    if unknown:
        where = key or "the root config"
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(map(str, unknown))} for {target}; it accepts "
            f"{', '.join(sorted(allowed))}"
        )


def check_config(cfg: DictConfig, root_keys: set[str]) -> None:
    """Raise :class:`ConfigError` for unknown root keys, unknown keys of targets, and unset ``???`` values.

    Args:
        cfg: the composed config (struct mode as Hydra gives it).
        root_keys: the keys allowed at the root.
    """
    for key in cfg.keys():
        if isinstance(cfg._get_node(key), DictConfig | ListConfig) or OmegaConf.is_missing(cfg, key):
            continue
        try:
            cfg[key]  # resolves ${required:...}
        except InterpolationResolutionError as err:
            cause = err.__cause__ or err.__context__
            raise (cause if isinstance(cause, ConfigError) else ConfigError(f"{key}: {err}")) from None
    unknown = sorted(set(cfg.keys()) - root_keys)
    if unknown:
        raise ConfigError(
            f"unknown top-level key(s) {', '.join(unknown)}; the config has {', '.join(sorted(root_keys))}"
        )
    missing = sorted(k for k in _missing_keys(cfg) if k != "data.root")  # data.root: the DataModule explains
    if missing:
        raise ConfigError(
            f"{', '.join(missing)}: mandatory value not set (???): pass it on the command "
            f"line, e.g. {missing[0]}=..."
        )
    for key, node in target_nodes(cfg):
        _check_target(key, node)


def _missing_keys(node, key: str = "") -> Iterator[str]:
    if isinstance(node, DictConfig):
        for k in node.keys():
            full = f"{key}.{k}" if key else str(k)
            if OmegaConf.is_missing(node, k):
                yield full
            elif not OmegaConf.is_interpolation(node, k):
                yield from _missing_keys(node._get_node(k), full)
