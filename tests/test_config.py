"""The Hydra configs compose and instantiate: every row of the paper's Table 6 is one override line."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from gcmvs.consistency import GCPenalty
from gcmvs.losses import CrossEntropyLoss, DepthRegressionLoss
from gcmvs.models import CasMVSNet, GCMVSNet, TransMVSNet

CONF = Path(__file__).resolve().parents[1] / "conf"

# (overrides, model class, loss class, focal gamma, GC enabled, max_penalty) — the rows of docs/models.md
TABLE6 = [
    ("model=casmvsnet loss=smooth_l1 gc=off", CasMVSNet, DepthRegressionLoss, None, False, 2.0),
    ("model=casmvsnet loss=smooth_l1 gc=default", CasMVSNet, DepthRegressionLoss, None, True, 2.0),
    ("model=transmvsnet loss=focal gc=off", TransMVSNet, CrossEntropyLoss, 2.0, False, 2.0),
    ("model=transmvsnet loss=focal gc=default", TransMVSNet, CrossEntropyLoss, 2.0, True, 2.0),
    ("model=transmvsnet loss=ce gc=off", TransMVSNet, CrossEntropyLoss, 0.0, False, 2.0),
    ("model=transmvsnet loss=ce gc=default", TransMVSNet, CrossEntropyLoss, 0.0, True, 2.0),
    ("model=gcmvsnet loss=ce gc=off", GCMVSNet, CrossEntropyLoss, 0.0, False, 2.0),
    ("", GCMVSNet, CrossEntropyLoss, 0.0, True, 2.0),
    ("gc=max3", GCMVSNet, CrossEntropyLoss, 0.0, True, 3.0),
]


def compose_train(overrides: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("train", overrides=overrides.split())


@pytest.mark.parametrize(("overrides", "model_cls", "loss_cls", "gamma", "gc_on", "max_penalty"), TABLE6)
def test_table6_rows_instantiate(overrides, model_cls, loss_cls, gamma, gc_on, max_penalty):
    cfg = compose_train(overrides)
    model, loss = instantiate(cfg.model), instantiate(cfg.loss)
    assert type(model) is model_cls
    assert type(loss) is loss_cls
    if gamma is not None:
        assert loss.gamma == gamma
    assert isinstance(loss.penalty, GCPenalty)  # the gc group is handed to the loss
    assert loss.penalty.enabled is gc_on
    assert loss.penalty.max_penalty == max_penalty
    assert loss.penalty.pixel_thresh == (1.0, 0.5, 0.25)
    assert loss.penalty.depth_thresh == (0.01, 0.005, 0.0025)
    assert loss.penalty.num_gc_views == 8


def test_other_modifications_are_model_switches():
    plain = instantiate(compose_train("model=transmvsnet model.feature=plain model.norm=bn").model)
    gcstyle = instantiate(compose_train("model=transmvsnet model.feature=deformable model.norm=gn_ws").model)
    assert type(plain.feature) is not type(gcstyle.feature)
    names = {type(m).__name__ for m in plain.modules()}
    assert "BatchNorm2d" in names and "BatchNorm3d" in names
    names = {type(m).__name__ for m in gcstyle.modules()}
    assert "GroupNorm" in names and not {"BatchNorm2d", "BatchNorm3d"} & names
