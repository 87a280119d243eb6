"""Reference checkpoint mapping, loader errors, the convert command and the reference input/output format."""

import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from gcmvs.geometry import scale_intrinsics
from gcmvs.models import GCMVSNet
from gcmvs.models.reference import (
    forward_reference_format,
    load_gcmvs_checkpoint,
    load_reference_checkpoint,
    main,
    reference_key_map,
    to_reference_state_dict,
)

SPEC = Path(__file__).resolve().parents[2] / "shared" / "spec" / "official-state-dict.txt"
# tensors per reference prefix (official-state-dict.txt: 361 tensors, 1,235,979 parameters)
PREFIX_COUNTS = {
    "feature.": 125,
    "FMT_with_pathway.": 132,
    "cost_regularization.0.": 31,
    "cost_regularization.1.": 31,
    "cost_regularization.2.": 31,
    "DepthNet.pixel_wise_net.": 11,
}


def official_shapes() -> dict[str, tuple[int, ...]]:
    shapes = {}
    for line in SPEC.read_text().splitlines():
        m = re.fullmatch(r"(\S+) \(([\d, ]*)\)", line.strip())
        if m:
            shapes[m.group(1)] = tuple(int(x) for x in m.group(2).replace(" ", "").split(",") if x)
    return shapes


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return GCMVSNet()


def random_reference_state(model, seed=0) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return {k: torch.randn(v.shape, generator=gen) for k, v in to_reference_state_dict(model).items()}


def test_mapping_is_one_to_one_with_the_reference_layout(model):
    mapping = reference_key_map(model)
    assert len(mapping) == len(set(mapping.values())) == 361 == len(model.state_dict())
    for prefix, count in PREFIX_COUNTS.items():
        assert sum(v.startswith(prefix) for v in mapping.values()) == count
    assert sum(v.numel() for v in to_reference_state_dict(model).values()) == 1_235_979


@pytest.mark.skipif(not SPEC.is_file(), reason=f"reference key list not found ({SPEC.name} in shared/spec)")
def test_every_official_key_is_consumed_exactly_once_with_equal_shape(model):
    official = official_shapes()
    assert len(official) == 361
    ours = to_reference_state_dict(model)
    assert sorted(ours) == sorted(official)
    assert {k: tuple(v.shape) for k, v in ours.items()} == official
    for prefix, count in PREFIX_COUNTS.items():
        assert sum(k.startswith(prefix) for k in official) == count


@pytest.mark.parametrize("layout", ["checkpoint", "bare", "data_parallel"])
def test_random_reference_state_dict_round_trips_bit_exactly(model, tmp_path, layout):
    state = random_reference_state(model)
    if layout == "data_parallel":
        state_file = {"module." + k: v for k, v in state.items()}
    else:
        state_file = state
    obj = {"epoch": 7, "model": state_file, "optimizer": {"state": {}, "param_groups": []}}
    path = tmp_path / "ref.ckpt"
    torch.save(obj if layout == "checkpoint" else state_file, path)
    loaded = load_reference_checkpoint(path, depth_interval_ratios=(1.6, 0.7, 0.3))
    assert not loaded.training and loaded.depth_interval_ratios == (1.6, 0.7, 0.3)
    back = to_reference_state_dict(loaded)
    assert back.keys() == state.keys()
    assert all(torch.equal(back[k], state[k]) for k in state)


def test_missing_unknown_and_misshaped_keys_are_listed(model, tmp_path):
    state = random_reference_state(model)
    path = tmp_path / "bad.ckpt"
    broken = dict(state)
    del broken["cost_regularization.1.conv7.gn.bias"]
    broken["DepthNet.extra.weight"] = torch.zeros(3)
    torch.save({"model": broken}, path)
    with pytest.raises(ValueError) as err:
        load_reference_checkpoint(path)
    msg = str(err.value)
    assert str(path) in msg and "missing keys ['cost_regularization.1.conv7.gn.bias']" in msg
    assert "unknown keys ['DepthNet.extra.weight']" in msg

    misshaped = dict(state, **{"feature.inner1.weight": torch.zeros(32, 8, 1, 1)})
    torch.save(misshaped, path)
    with pytest.raises(ValueError, match=r"feature\.inner1\.weight: checkpoint \(32, 8, 1, 1\)"):
        load_reference_checkpoint(path)


def test_unreadable_inputs_give_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.ckpt"):
        load_reference_checkpoint(tmp_path / "nope.ckpt")
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.ckpt: not a readable"):
        load_reference_checkpoint(junk)
    torch.save({"epoch": 1, "note": "no weights"}, junk)
    with pytest.raises(ValueError, match="state dict of tensors"):
        load_reference_checkpoint(junk)


def test_convert_command_writes_atomically_and_refuses_to_overwrite(model, tmp_path, capsys):
    state = random_reference_state(model, seed=1)
    src, dst = tmp_path / "ref.ckpt", tmp_path / "out" / "gcmvs.ckpt"
    dst.parent.mkdir()
    torch.save({"epoch": 1, "model": state, "optimizer": {}}, src)
    assert main(["convert", str(src), str(dst), "--depth-interval-ratios", "1.6", "0.7", "0.3"]) == 0
    obj = torch.load(dst, weights_only=True)
    assert obj["format"] == "gcmvs" and obj["hparams"]["depth_interval_ratios"] == [1.6, 0.7, 0.3]
    converted = load_gcmvs_checkpoint(dst)
    assert all(torch.equal(v, state[k]) for k, v in to_reference_state_dict(converted).items())
    assert sorted(p.name for p in dst.parent.iterdir()) == ["gcmvs.ckpt"]  # no temporary file left

    before = dst.read_bytes()
    assert main(["convert", str(src), str(dst)]) == 1
    assert "exists" in capsys.readouterr().err and dst.read_bytes() == before
    torch.save({"epoch": 1, "model": random_reference_state(model, seed=2)}, src)
    assert main(["convert", str(src), str(dst), "--force"]) == 0
    assert dst.read_bytes() != before


def test_convert_module_entry_point_reports_errors(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcmvs.models.reference",
            "convert",
            str(tmp_path / "missing.ckpt"),
            str(tmp_path / "out.ckpt"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1
    assert "missing.ckpt: no such checkpoint file" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out.ckpt").exists()


def test_reference_format_forward_equals_the_batch_forward(model):
    gen = torch.Generator().manual_seed(3)
    b, v, h, w = 1, 3, 32, 64
    k = torch.tensor([[70.0, 0.0, 31.0], [0.0, 70.0, 16.0], [0.0, 0.0, 1.0]]).expand(b, v, 3, 3)
    e = torch.eye(4).repeat(b, v, 1, 1)
    e[:, 1, 0, 3], e[:, 2, 0, 3] = 30.0, -30.0
    imgs = torch.rand(b, v, 3, h, w, generator=gen)
    depth_values = torch.linspace(425.0, 931.0, 192)[None]
    proj = {}
    for stage, scale in zip(("stage1", "stage2", "stage3"), (4, 2, 1), strict=True):
        p = torch.zeros(b, v, 2, 4, 4)
        p[:, :, 0] = e
        p[:, :, 1, :3, :3] = scale_intrinsics(k, 1.0 / scale)
        proj[stage] = p
    with torch.no_grad():
        ref_out = forward_reference_format(model, imgs, proj, depth_values)
        ours = model({"imgs": imgs, "intrinsics": k, "extrinsics": e, "depth_values": depth_values})
    for stage, o in ours.items():
        assert set(ref_out[stage]) == {"depth", "photometric_confidence", "prob_volume", "depth_values"}
        assert torch.equal(ref_out[stage]["prob_volume"], o["prob_volume"])
        assert torch.equal(ref_out[stage]["photometric_confidence"], o["confidence"])
        assert torch.equal(ref_out[stage]["depth"], o["depth"])
    for key, value in ref_out["stage3"].items():
        assert ref_out[key] is value
    with pytest.raises(KeyError, match="stage2"):
        forward_reference_format(
            model, imgs, {"stage1": proj["stage1"], "stage3": proj["stage3"]}, depth_values
        )
