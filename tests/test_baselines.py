"""Baseline pipelines of the paper's Table 6 (CasMVSNet, TransMVSNet) on the shared cascade, ± GC.

Float comparisons (error model): float64 results against float64 references round ~10–10³ times at
eps ≈ 2.2e-16 relative to O(1)–O(10³) magnitudes, ≲ 1e-13 relative, below the 1e-12 … 1e-9 tolerances
used; float32 comparisons carry their own comment."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from torch import nn

from gcmvs.geometry import homography_warp, projection_matrix
from gcmvs.models import CascadeMVSNet, CasMVSNet, GCMVSNet, TransMVSNet
from gcmvs.models.cascade import regression_confidence, soft_argmin
from gcmvs.models.cost_volume import PixelwiseNet, variance_volume
from gcmvs.models.dcn import DeformConv2d, ModulatedDeformConv
from gcmvs.models.feature import DeformableFPN, PlainFPN
from gcmvs.models.fmt import FMTWithPathway
from gcmvs.models.layers import GroupNorm, WSConv2d, WSConv3d, WSConvTranspose3d

CONF = Path(__file__).resolve().parents[1] / "conf"


def random_batch(b: int = 2, n: int = 3, h: int = 32, w: int = 64, seed: int = 0) -> dict:
    """Random images, a row of cameras looking down +z, depth range [425, 931]."""
    gen = torch.Generator().manual_seed(seed)
    k = torch.tensor([[80.0, 0.0, w / 2], [0.0, 80.0, h / 2], [0.0, 0.0, 1.0]]).expand(b, n, 3, 3).clone()
    e = torch.eye(4).repeat(b, n, 1, 1)
    e[:, :, 0, 3] = 40.0 * torch.arange(n) * (-1.0) ** torch.arange(n)
    dv = torch.from_numpy(np.arange(425.0, 425.0 + 2.65 * 192, 2.65, dtype=np.float32)[:192]).expand(b, 192)
    return {
        "imgs": torch.rand(b, n, 3, h, w, generator=gen),
        "intrinsics": k,
        "extrinsics": e,
        "depth_values": dv.clone(),
    }


# ----------------------------------------------------------------------------------------------------
# parameter counts, derived by hand from the layer definitions


def conv_norm(cin: int, cout: int, k: int) -> int:
    """Conv without bias (k^d taps) followed by a norm with γ and β."""
    return k * cin * cout + 2 * cout


def costregnet_params(cin: int, c: int = 8) -> int:
    enc = [
        (cin, c),
        (c, 2 * c),
        (2 * c, 2 * c),
        (2 * c, 4 * c),
        (4 * c, 4 * c),
        (4 * c, 8 * c),
        (8 * c, 8 * c),
    ]
    dec = [(8 * c, 4 * c), (4 * c, 2 * c), (2 * c, c)]
    return sum(conv_norm(i, o, 27) for i, o in enc + dec) + 27 * c  # + the plain `prob` conv


def dcnv2_params(cin: int, cout: int) -> int:
    """3×3 DCNv2: weight, bias, and the offset/mask predictor conv (27 outputs, with bias)."""
    return 9 * cin * cout + cout + 27 * 9 * cin + 27


def arf_head_params(first_kernel: int, cout: int, c: int = 32) -> int:
    return conv_norm(c, c, first_kernel**2) + 2 * dcnv2_params(c, c) + 2 * 2 * c + dcnv2_params(c, cout)


PLAIN_FPN = 48_920
PLAIN_HEADS = 32 * 32 + 9 * 32 * 16 + 9 * 32 * 8
FMT = 68_352 + 3_520


def test_parameter_counts():
    assert costregnet_params(1) == 291_312
    arf_heads = arf_head_params(1, 32) + arf_head_params(3, 16) + arf_head_params(3, 8)
    arf_fpn = PLAIN_FPN - PLAIN_HEADS + arf_heads
    assert arf_fpn == 202_915 == sum(p.numel() for p in PlainFPN(arf=True).parameters())
    trans_view_weights = (16 + 32) + (16 * 8 + 16) + (8 + 1)  # PixelwiseNet 1→16→8→1 with BatchNorm
    expected = {
        CasMVSNet: PLAIN_FPN + sum(costregnet_params(c) for c in (32, 16, 8)),
        TransMVSNet: arf_fpn + FMT + 3 * costregnet_params(1) + trans_view_weights,
        GCMVSNet: 289_834 + FMT + 3 * costregnet_params(1) + 337,
    }
    assert expected == {CasMVSNet: 934_304, TransMVSNet: 1_148_924, GCMVSNet: 1_235_979}
    for cls, count in expected.items():
        assert sum(p.numel() for p in cls().parameters()) == count
        # GroupNorm and BatchNorm both carry γ and β: the norm switch keeps the count
        other = "bn" if cls is GCMVSNet else "gn_ws"
        assert sum(p.numel() for p in cls(norm=other).parameters()) == count


# ----------------------------------------------------------------------------------------------------
# components against naive versions


def _cameras(b: int, s: int, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Reference and S source projection matrices [B, 4, 4], [B, S, 4, 4] with sideways baselines."""
    k = torch.tensor([[30.0, 0.0, (w - 1) / 2], [0.0, 30.0, (h - 1) / 2], [0.0, 0.0, 1.0]])
    e = torch.eye(4).repeat(b, s + 1, 1, 1)
    e[:, :, 0, 3] = torch.linspace(-3.0, 3.0, s + 1)
    e[:, :, 1, 3] = torch.arange(b, dtype=torch.float32)[:, None] * 0.5
    p = projection_matrix(k.expand(b, s + 1, 3, 3), e)
    return p[:, 0], p[:, 1:]


def test_variance_volume_matches_view_loop():
    torch.manual_seed(0)
    b, s, c, d, h, w = 2, 3, 4, 5, 6, 8
    ref, src = torch.randn(b, c, h, w), torch.randn(b, s, c, h, w)
    ref_proj, src_projs = _cameras(b, s, h, w)
    hypos = 20.0 + 10.0 * torch.rand(b, d, h, w)
    got = variance_volume(ref, src, ref_proj, src_projs, hypos)
    assert got.shape == (b, c, d, h, w) and got.dtype == torch.float32
    # float64, one view at a time, the textbook two-pass variance over the N = S + 1 views
    views = [ref.double()[:, :, None].expand(b, c, d, h, w)]
    views += [
        homography_warp(src[:, i].double(), src_projs[:, i].double(), ref_proj.double(), hypos.double())
        for i in range(s)
    ]
    mean = sum(views) / (s + 1)
    want = sum((v - mean) ** 2 for v in views) / (s + 1)
    # Error model: float32 warps (grid position ~10·eps·|u| ≈ 1e-5 px x slope ~1 of the features) and the
    # 4-view mean/variance (~10 roundings of eps ≈ 1.19e-7 at |f|² ≲ 10): ≲ 1e-5 in practice, 1e-5 + 1e-5·|y|.
    # The float64 identity below: ~10 roundings of 2.2e-16 at ≲ 10, ≤ 1e-10.
    torch.testing.assert_close(got.double(), want, rtol=1e-5, atol=1e-5)
    # and CasMVSNet's form E[f²] − E[f]²
    torch.testing.assert_close(want, sum(v**2 for v in views) / (s + 1) - mean**2, rtol=0, atol=1e-10)
    assert (got >= 0).all()


def test_variance_volume_is_zero_for_identical_views():
    """Sources that are the reference (same camera, same features) agree at every plane."""
    torch.manual_seed(1)
    b, s, c, d, h, w = 1, 2, 3, 4, 5, 7
    ref = torch.randn(b, c, h, w, dtype=torch.float64)
    ref_proj, _ = _cameras(b, s, h, w)
    ref_proj = ref_proj.double()
    hypos = 10.0 + 5.0 * torch.rand(b, d, h, w, dtype=torch.float64)
    same = ref[:, None].repeat(1, s, 1, 1, 1)
    got = variance_volume(ref, same, ref_proj, ref_proj[:, None].repeat(1, s, 1, 1), hypos)
    assert got.dtype == torch.float64 and got.abs().max() < 1e-12


def test_soft_argmin_is_the_expected_depth_and_differentiable():
    torch.manual_seed(2)
    logits = torch.randn(2, 8, 3, 4, dtype=torch.float64, requires_grad=True)
    prob = logits.softmax(1)
    hypos = 400.0 + 10.0 * torch.rand(2, 8, 3, 4, dtype=torch.float64).cumsum(1)
    depth = soft_argmin(prob, hypos)
    want = torch.zeros(2, 3, 4, dtype=torch.float64)
    for d in range(8):
        want += prob[:, d] * hypos[:, d]
    torch.testing.assert_close(depth, want, rtol=0, atol=1e-9)
    depth.sum().backward()
    assert logits.grad.abs().sum() > 0
    # a one-hot distribution regresses exactly to its plane
    onehot = torch.zeros(1, 8, 1, 1, dtype=torch.float64)
    onehot[0, 5] = 1
    assert soft_argmin(onehot, hypos[:1, :, :1, :1]).item() == hypos[0, 5, 0, 0].item()


def test_regression_confidence_matches_pixel_loop():
    """CasMVSNet: mass of planes idx−1 … idx+2 around idx = floor(Σ_d p_d·d), clamped to [0, D−1]."""
    torch.manual_seed(3)
    d = 8
    logits = 3 * torch.randn(2, d, 3, 5)
    logits[0, 0, 0, 0], logits[0, -1, 0, 1] = 20.0, 20.0  # regressed plane at either end
    prob = logits.softmax(1)
    got = regression_confidence(prob)
    assert got.shape == (2, 3, 5) and not got.requires_grad
    p = prob.double().numpy()
    for b in range(2):
        for y in range(3):
            for x in range(5):
                idx = min(max(int(math.floor(sum(k * p[b, k, y, x] for k in range(d)))), 0), d - 1)
                want = sum(p[b, k, y, x] for k in range(idx - 1, idx + 3) if 0 <= k < d)
                assert got[b, y, x].item() == pytest.approx(want, abs=1e-6)
    assert got[0, 0, 0] > 0.99 and got[0, 0, 1] > 0.99


# ----------------------------------------------------------------------------------------------------
# switches and outputs


def _types(module: nn.Module) -> set[type]:
    return {type(m) for m in module.modules()}


@pytest.mark.parametrize("norm", ["gn_ws", "bn"])
@pytest.mark.parametrize("feature", ["deformable", "arf", "plain"])
def test_switches_change_module_types(feature, norm):
    torch.manual_seed(0)
    net = CasMVSNet(feature=feature, norm=norm)
    feat, rest = _types(net.feature), _types(net.cost_regularization)
    assert isinstance(net.feature, DeformableFPN if feature == "deformable" else PlainFPN)
    assert (DeformConv2d in feat) == (feature == "deformable")
    assert (ModulatedDeformConv in feat) == (feature != "plain")
    bns, ws = {nn.BatchNorm2d, nn.BatchNorm3d}, {WSConv2d, WSConv3d, WSConvTranspose3d}
    if norm == "bn":
        assert nn.BatchNorm2d in feat and nn.BatchNorm3d in rest
        assert not (feat | rest) & (ws | {nn.GroupNorm, GroupNorm})
    else:
        assert GroupNorm in feat and GroupNorm in rest and WSConv3d in rest and WSConv2d in feat
        assert not (feat | rest) & bns
    # every combination runs
    with torch.no_grad():
        out = net(random_batch(b=1, n=2, h=32, w=32))
    assert out["stage3"]["depth"].shape == (1, 32, 32) and torch.isfinite(out["stage3"]["depth"]).all()


def test_pipeline_components():
    cas, trans, gc = CasMVSNet(), TransMVSNet(), GCMVSNet()
    assert cas.fmt is None and cas.view_weight_net is None
    assert [r.conv0.conv.in_channels for r in cas.cost_regularization] == [32, 16, 8]  # variance volumes
    for net in (trans, gc):
        assert isinstance(net.fmt, FMTWithPathway) and isinstance(net.view_weight_net, PixelwiseNet)
        assert [r.conv0.conv.in_channels for r in net.cost_regularization] == [1, 1, 1]  # correlation
    assert [m.out_channels for m in trans.view_weight_net.modules() if isinstance(m, nn.Conv3d)] == [16, 8, 1]
    assert [m.out_channels for m in gc.view_weight_net.modules() if isinstance(m, nn.Conv3d)] == [8, 16, 8, 1]
    assert isinstance(trans.view_weight_net.conv0.bn, nn.BatchNorm3d)
    assert (cas.head, trans.head, gc.head) == ("regression", "wta", "wta")
    assert cas.depth_interval_ratios == (4.0, 2.0, 1.0) and trans.depth_interval_ratios == (4.0, 1.0, 0.5)
    # the generic cascade with its defaults is GC-MVSNet, key for key
    assert list(CascadeMVSNet().state_dict()) == list(gc.state_dict())
    # hparams rebuild the same network (what a checkpoint stores)
    for net in (cas, trans, gc, CascadeMVSNet(cost_volume="variance", view_weight_channels=None, fmt=False)):
        assert list(type(net)(**net.hparams).state_dict()) == list(net.state_dict())


@pytest.mark.parametrize("cls", [CasMVSNet, TransMVSNet])
def test_forward_shapes_and_heads(cls):
    torch.manual_seed(0)
    net = cls()
    batch = random_batch()
    out = net(batch)
    sizes = {"stage1": (8, 16), "stage2": (16, 32), "stage3": (32, 64)}
    for (stage, (h, w)), d in zip(sizes.items(), (48, 32, 8), strict=True):
        o = out[stage]
        assert o["depth"].shape == o["confidence"].shape == (2, h, w)
        assert o["prob_volume"].shape == o["depth_values"].shape == (2, d, h, w)
        assert all(torch.isfinite(t).all() for t in o.values())
        torch.testing.assert_close(o["prob_volume"].sum(1), torch.ones(2, h, w))
        assert not o["confidence"].requires_grad and ((o["confidence"] >= 0) & (o["confidence"] <= 1)).all()
        hyp = o["depth_values"]
        if cls is CasMVSNet:  # soft-argmin: differentiable, inside the planes' span
            assert o["depth"].requires_grad
            torch.testing.assert_close(o["depth"], soft_argmin(o["prob_volume"], hyp))
            assert ((o["depth"] >= hyp.amin(1) - 1e-3) & (o["depth"] <= hyp.amax(1) + 1e-3)).all()
            torch.testing.assert_close(o["confidence"], regression_confidence(o["prob_volume"]))
        else:  # winner-takes-all
            idx = o["prob_volume"].argmax(1, keepdim=True)
            assert torch.equal(o["depth"], hyp.gather(1, idx)[:, 0])
            assert torch.equal(o["confidence"], o["prob_volume"].amax(1))
    out["stage3"]["prob_volume"].sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.cost_regularization[2].parameters())


def test_bad_settings_raise_clear_errors():
    with pytest.raises(ValueError, match="feature must be one of"):
        CasMVSNet(feature="fancy")
    with pytest.raises(ValueError, match="norm must be one of"):
        TransMVSNet(norm="gn")
    with pytest.raises(ValueError, match="view_weight_channels apply to the correlation"):
        CascadeMVSNet(cost_volume="variance")
    with pytest.raises(ValueError, match="needs view_weight_channels"):
        CascadeMVSNet(view_weight_channels=None)
    with pytest.raises(ValueError, match="ws_per_output needs norm='gn_ws'"):
        CascadeMVSNet(norm="bn", ws_per_output=True)
    with pytest.raises(ValueError, match="multiples of 8"):
        CasMVSNet(ndepths=(48, 30, 8))
    with pytest.raises(ValueError, match="divisible by 32"):
        CasMVSNet()(random_batch(h=48))


def test_cpu_bfloat16_autocast_keeps_probabilities_fp32():
    torch.manual_seed(0)
    net = CasMVSNet()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        out = net(random_batch(b=1))
    for o in out.values():
        assert o["prob_volume"].dtype == o["depth"].dtype == torch.float32
        assert all(torch.isfinite(t).all() for t in o.values())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("cls", [CasMVSNet, TransMVSNet])
def test_cuda_float16_autocast_train_step(cls):
    torch.manual_seed(0)
    net = cls().cuda()
    batch = {k: v.cuda() for k, v in random_batch().items()}
    with torch.autocast("cuda", dtype=torch.float16):
        out = net(batch)
        loss = sum(o["prob_volume"].mean() + o["depth"].mean() for o in out.values())
    loss.backward()
    assert all(torch.isfinite(t).all() for o in out.values() for t in o.values())
    assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)
    net.eval()
    with torch.no_grad():
        gpu = net(batch)
        cpu = net.cpu()({k: v.cpu() for k, v in batch.items()})
    for stage in cpu:
        torch.testing.assert_close(
            gpu[stage]["prob_volume"].cpu(), cpu[stage]["prob_volume"], rtol=0, atol=1e-3
        )


# ----------------------------------------------------------------------------------------------------
# Hydra configs and a few training steps on a synthetic DTU scene, with and without GC

PIPELINES = {  # Table 6 row -> (model, loss)
    "casmvsnet": ("casmvsnet", "smooth_l1"),
    "transmvsnet": ("transmvsnet", "focal"),
    "transmvsnet_b": ("transmvsnet", "ce"),
    "gcmvsnet": ("gcmvsnet", "ce"),
}


def compose_train(model: str, loss: str, gc: str, *extra: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="train", overrides=[f"model={model}", f"loss={loss}", f"gc={gc}", *extra])


def test_model_configs_instantiate_the_presets():
    for name, cls in (("casmvsnet", CasMVSNet), ("transmvsnet", TransMVSNet)):
        cfg = compose_train(name, "ce", "off", "model.norm=gn_ws", "model.feature=deformable")
        net = instantiate(cfg.model)
        assert type(net) is cls and isinstance(net.feature, DeformableFPN)
        assert net.hparams["norm"] == "gn_ws" and GroupNorm in _types(net.cost_regularization)
    assert instantiate(compose_train("casmvsnet", "smooth_l1", "off").model).hparams == CasMVSNet().hparams
    assert instantiate(compose_train("transmvsnet", "focal", "off").model).hparams == TransMVSNet().hparams


def _crop_width(batch: dict, left: int, width: int) -> dict:
    """Crop columns [left, left + width) of the full-resolution maps (left divisible by 4) and shift cx."""
    out = dict(batch, imgs=batch["imgs"][..., left : left + width], intrinsics=batch["intrinsics"].clone())
    out["intrinsics"][..., 0, 2] -= left
    for key in ("depth", "mask", "src_depths"):
        out[key] = {
            s: m[..., left // k : (left + width) // k]
            for (s, m), k in zip(batch[key].items(), (4, 2, 1), strict=True)
        }
    return out


@pytest.fixture(scope="module")
def dtu_batch(tmp_path_factory):
    """One synthetic DTU sample: N = 3 network views, M = 4 GC views, cropped from 64×80 to 64×64."""
    from torch.utils.data import default_collate

    from gcmvs.data.datasets import DTUTrainDataset
    from gcmvs.data.synthetic import generate

    root = tmp_path_factory.mktemp("dtu")
    generate("dtu", root, scenes=1, views=6, height=64, width=80, seed=0, progress=False)
    ds = DTUTrainDataset(root, [1], num_views_net=3, num_gc_views=4, lights=[3])
    batch = _crop_width(default_collate([ds[0]]), 8, 64)
    batch["imgs"] = batch["imgs"][:, :3]  # the network's views; the GC uses all cameras
    assert all(m.any() for m in batch["mask"].values())
    return batch


STEPS = 6


def _train(model_name: str, loss_name: str, gc: str, batch: dict) -> tuple[list[float], dict]:
    cfg = compose_train(model_name, loss_name, gc, "gc.num_gc_views=4")
    torch.manual_seed(0)
    model = instantiate(cfg.model)
    loss_fn = instantiate(cfg.loss)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(STEPS):
        opt.zero_grad()
        loss, logs = loss_fn(model(batch), batch)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return losses, logs


@pytest.mark.slow
@pytest.mark.parametrize("pipeline", list(PIPELINES))
def test_pipeline_trains_with_and_without_gc(pipeline, dtu_batch):
    model_name, loss_name = PIPELINES[pipeline]
    plain, plain_logs = _train(model_name, loss_name, "off", dtu_batch)
    gc, gc_logs = _train(model_name, loss_name, "default", dtu_batch)
    for losses in (plain, gc):
        assert all(math.isfinite(v) for v in losses)
        assert np.mean(losses[-2:]) < 0.95 * np.mean(losses[:2]), losses
    # same initialisation, same first prediction: the penalty (≥ 1, > 1 where inconsistent) raises the loss
    assert gc[0] > plain[0]
    assert plain_logs["mean_penalty"] == 1.0 and 1.0 < gc_logs["mean_penalty"] <= 2.0  # gc=off: ξp = 1
