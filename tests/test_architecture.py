"""Which way imports go: Lightning (and the training stack it brings: Rich, the loggers) is loaded only by the
training layer, ``gcmvs.lit`` and the entry points above it — inference, fusion and scoring never load it."""

from __future__ import annotations

import json
import subprocess
import sys

# the inference / fusion / scoring side, the command lines and the library modules they run
BELOW_LIGHTNING = (
    "gcmvs.test",
    "gcmvs.fusion",
    "gcmvs.evaluation",
    "gcmvs.evaluation.blendedmvs",
    "gcmvs.evaluate",
    "gcmvs.inference",
    "gcmvs.models.checkpoint",
    "gcmvs.metrics",
    "gcmvs.atomic",
)
TRAINING_STACK = ("lightning", "pytorch_lightning", "rich", "wandb", "tensorboard")

_PROBE = f"""
import importlib, json, sys
stack = {TRAINING_STACK!r}
loaded = lambda: sorted({{m.split(".")[0] for m in sys.modules}} & set(stack))
for name in {BELOW_LIGHTNING!r}:
    importlib.import_module(name)
below = loaded()
importlib.import_module("gcmvs.lit")
print(json.dumps({{"below": below, "lit": loaded()}}))
"""


def test_inference_fusion_and_scoring_do_not_load_lightning():
    proc = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    found = json.loads(proc.stdout.strip().splitlines()[-1])
    assert found["below"] == []
    assert "lightning" in found["lit"]  # the probe sees Lightning where it is loaded
