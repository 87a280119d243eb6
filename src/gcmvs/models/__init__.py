"""GC-MVSNet and the baselines of its Table 6 (CasMVSNet, TransMVSNet): layers, cost volumes, 3-D U-Nets,
depth hypotheses and the configurable cascade.

Public names are imported lazily so that submodules (e.g. ``layers``, used by the feature network) can be
imported without pulling in the whole cascade, which would be circular.
"""

from importlib import import_module

_EXPORTS = {
    "CascadeMVSNet": "gcmvs.models.cascade",
    "CasMVSNet": "gcmvs.models.casmvsnet",
    "GCMVSNet": "gcmvs.models.gcmvsnet",
    "TransMVSNet": "gcmvs.models.transmvsnet",
    "CostRegNet": "gcmvs.models.regularization",
    "PixelwiseNet": "gcmvs.models.cost_volume",
    "load_reference_checkpoint": "gcmvs.models.reference",
    "to_reference_state_dict": "gcmvs.models.reference",
    "forward_reference_format": "gcmvs.models.reference",
    "load_gcmvs_checkpoint": "gcmvs.models.reference",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'gcmvs.models' has no attribute {name!r}")
