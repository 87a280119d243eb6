"""Tests for gcmvs.losses against naive float64 per-pixel loops (loop over b, y, x, d).

Float comparisons (error model): float64 results against float64 references round ~10–10³ times at
eps ≈ 2.2e-16 relative to O(1)–O(10³) magnitudes, ≲ 1e-13 relative, below the 1e-12 … 1e-9 tolerances
used; float32 comparisons carry their own comment.
Values compared with ``rel=1e-12`` or tighter are float64 throughout."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from gcmvs.consistency import GCPenalty
from gcmvs.losses import (
    CrossEntropyLoss,
    DepthRegressionLoss,
    focal_cross_entropy,
    gt_plane_index,
    in_hypothesis_range,
)

CONF = Path(__file__).resolve().parents[1] / "conf" / "loss"
STAGES = ("stage1", "stage2", "stage3")
SIZES = ((3, 4), (4, 5), (5, 6))
PLANES = (6, 5, 4)


# ----------------------------------------------------------------------------------------------------
# synthetic inputs


def make_case(
    seed: int = 0, batch: int = 2, dtype=torch.float64, max_penalty: float = 3.0, num_views: int = 4
):
    """Outputs, batch and penalty maps: random hypotheses, GT partly out of range, uneven masks."""
    g = torch.Generator().manual_seed(seed)
    outputs, depth_gt, mask, xi = {}, {}, {}, {}
    for stage, (h, w), d in zip(STAGES, SIZES, PLANES, strict=True):
        start = 400 + 100 * torch.rand(batch, 1, h, w, generator=g, dtype=dtype)
        steps = 1 + 4 * torch.rand(batch, d - 1, h, w, generator=g, dtype=dtype)
        hyp = torch.cat([start, start + steps.cumsum(1)], 1)  # [B, D, h, w] increasing
        lo, hi = hyp[:, 0], hyp[:, -1]
        gt = lo - 3 + (hi - lo + 6) * torch.rand(batch, h, w, generator=g, dtype=dtype)  # some out of range
        logits = (2 * torch.randn(batch, d, h, w, generator=g, dtype=dtype)).requires_grad_()
        prob = logits.softmax(1)
        wta = hyp.gather(1, prob.argmax(1, keepdim=True)).squeeze(1)
        keep = torch.rand(batch, h, w, generator=g) < torch.linspace(0.8, 0.4, batch)[:, None, None]
        keep[:, 0, 0] = True  # every sample has at least one valid pixel
        outputs[stage] = {"depth": wta, "prob_volume": prob, "depth_values": hyp, "logits": logits}
        depth_gt[stage] = gt.to(dtype)
        mask[stage] = keep
        count = torch.randint(0, num_views + 1, (batch, h, w), generator=g)
        xi[stage] = (1 + (max_penalty - 1) * count / num_views).to(dtype)
    return outputs, {"depth": depth_gt, "mask": mask}, xi


class StubPenalty:
    """A GC penalty stand-in returning known maps; records what it was called with."""

    def __init__(self, xi: dict, requires_grad: bool = False):
        self.xi = {k: v.clone().requires_grad_(requires_grad) for k, v in xi.items()}
        self.calls = []

    def __call__(self, stage, depth, batch):
        self.calls.append((stage, depth, torch.is_grad_enabled()))
        frac = (self.xi[stage] > 1).double().mean()
        return self.xi[stage], {"frac_inconsistent": frac}


# ----------------------------------------------------------------------------------------------------
# naive references


def naive_stage(loss_at, mask, xi, reduction):
    """Reduce per-pixel losses with explicit loops. loss_at(b, y, x) -> float or None (= pixel excluded)."""
    batch, h, w = mask.shape
    sums, counts = [], []
    for b in range(batch):
        s, n = 0.0, 0
        for y in range(h):
            for x in range(w):
                if not mask[b, y, x]:
                    continue
                value = loss_at(b, y, x)
                if value is None:
                    continue
                s += (1.0 if xi is None else float(xi[b, y, x])) * value
                n += 1
        sums.append(s)
        counts.append(n)
    if reduction == "per_sample":
        return sum(s / (n + 1e-6) for s, n in zip(sums, counts, strict=True)) / batch
    return sum(sums) / max(sum(counts), 1)


def naive_ce(out, gt, mask, xi, gamma=0.0, out_of_range="snap", reduction="per_sample"):
    prob = out["prob_volume"].detach().double()
    hyp = out["depth_values"].double()
    gt = gt.double()

    def at(b, y, x):
        planes = [float(hyp[b, d, y, x]) for d in range(hyp.shape[1])]
        g = float(gt[b, y, x])
        if out_of_range == "mask" and not min(planes) <= g <= max(planes):
            return None
        best = 0
        for d in range(1, len(planes)):
            if abs(planes[d] - g) < abs(planes[best] - g):  # strict: ties keep the lower index
                best = d
        p = float(prob[b, best, y, x])
        return -((1 - p) ** gamma) * math.log(p + 1e-6)

    return naive_stage(at, mask, xi, reduction)


def naive_smooth_l1(depth, gt, mask, xi, beta=1.0, reduction="pooled"):
    def at(b, y, x):
        diff = abs(float(depth[b, y, x]) - float(gt[b, y, x]))
        if beta == 0:
            return diff
        return 0.5 * diff * diff / beta if diff < beta else diff - 0.5 * beta

    return naive_stage(at, mask, xi, reduction)


def naive_total(stage_fn, weights):
    return sum(w * stage_fn(stage) for stage, w in zip(STAGES, weights, strict=True))


# ----------------------------------------------------------------------------------------------------
# cross-entropy / focal


@pytest.mark.parametrize("reduction", ["per_sample", "pooled"])
@pytest.mark.parametrize("out_of_range", ["snap", "mask"])
@pytest.mark.parametrize("with_penalty", [False, True])
def test_cross_entropy_matches_naive_loop(reduction, out_of_range, with_penalty):
    outputs, batch, xi = make_case(seed=1)
    weights = (1.0, 1.0, 2.0)
    penalty = StubPenalty(xi) if with_penalty else None
    loss_fn = CrossEntropyLoss(weights, penalty=penalty, reduction=reduction, out_of_range=out_of_range)
    total, logs = loss_fn(outputs, batch)

    def stage_ref(s):
        return naive_ce(
            outputs[s],
            batch["depth"][s],
            batch["mask"][s],
            xi[s] if with_penalty else None,
            out_of_range=out_of_range,
            reduction=reduction,
        )

    for s in STAGES:
        assert logs[f"{s}/loss"].item() == pytest.approx(stage_ref(s), rel=1e-12)
    assert total.item() == pytest.approx(naive_total(stage_ref, weights), rel=1e-12)
    assert logs["loss"].item() == pytest.approx(total.item(), rel=1e-15)
    assert logs["loss_unweighted"].item() == pytest.approx(sum(stage_ref(s) for s in STAGES), rel=1e-12)
    assert total.requires_grad


def test_gamma_zero_is_exactly_cross_entropy_and_gamma_two_matches_formula():
    outputs, batch, xi = make_case(seed=2)
    ce, _ = CrossEntropyLoss(penalty=StubPenalty(xi))(outputs, batch)
    focal0, _ = CrossEntropyLoss(penalty=StubPenalty(xi), gamma=0.0)(outputs, batch)
    assert torch.equal(ce, focal0)
    # γ → 0 is continuous into CE
    tiny, _ = CrossEntropyLoss(penalty=StubPenalty(xi), gamma=1e-9)(outputs, batch)
    assert tiny.item() == pytest.approx(ce.item(), rel=1e-7)

    focal2, logs = CrossEntropyLoss(penalty=StubPenalty(xi), gamma=2.0)(outputs, batch)
    for s in STAGES:
        ref = naive_ce(outputs[s], batch["depth"][s], batch["mask"][s], xi[s], gamma=2.0)
        assert logs[f"{s}/loss"].item() == pytest.approx(ref, rel=1e-12)
    assert focal2.item() < ce.item()  # (1 - p)^2 < 1 down-weights every pixel


def test_gather_equals_one_hot_sum():
    outputs, batch, _ = make_case(seed=3)
    out, gt = outputs["stage2"], batch["depth"]["stage2"]
    index = gt_plane_index(out["depth_values"], gt)
    onehot = torch.zeros_like(out["prob_volume"]).scatter_(1, index.unsqueeze(1), 1.0)
    dense = -(onehot * torch.log(out["prob_volume"] + 1e-6)).sum(1)
    torch.testing.assert_close(focal_cross_entropy(out["prob_volume"], index), dense, rtol=0, atol=0)


def test_gt_plane_index_known_geometry():
    hyp = torch.tensor([1.0, 2.0, 3.0, 4.0]).view(1, 4, 1, 1).expand(1, 4, 1, 7)
    gt = torch.tensor([[[0.2, 1.0, 1.5, 2.4, 2.6, 4.0, 9.0]]])
    # 1.5 is a tie between planes 0 and 1 -> lower; below/above the range snaps to the edge plane
    assert gt_plane_index(hyp, gt).tolist() == [[[0, 0, 0, 1, 2, 3, 3]]]
    # the range is closed: GT on the first/last plane is in range
    assert in_hypothesis_range(hyp, gt).tolist() == [[[False, True, True, True, True, True, False]]]


def test_snap_supervises_edge_plane_and_mask_drops_it():
    # one sample, two pixels: pixel 0 in range (nearest plane 1), pixel 1 above the range (edge plane 2)
    hyp = torch.tensor([10.0, 20.0, 30.0], dtype=torch.float64).view(1, 3, 1, 1).expand(1, 3, 1, 2)
    prob = torch.tensor([[0.2, 0.5, 0.3], [0.1, 0.1, 0.8]], dtype=torch.float64).T.reshape(1, 3, 1, 2)
    gt = torch.tensor([[[19.0, 45.0]]], dtype=torch.float64)
    mask = torch.ones(1, 1, 2, dtype=torch.bool)
    outputs = {"stage1": {"depth": hyp[:, 0], "prob_volume": prob, "depth_values": hyp}}
    batch = {"depth": {"stage1": gt}, "mask": {"stage1": mask}}
    snap, _ = CrossEntropyLoss([1.0], out_of_range="snap")(outputs, batch)
    drop, _ = CrossEntropyLoss([1.0], out_of_range="mask")(outputs, batch)
    ln = math.log
    assert snap.item() == pytest.approx(-(ln(0.5 + 1e-6) + ln(0.8 + 1e-6)) / (2 + 1e-6), rel=1e-12)
    assert drop.item() == pytest.approx(-ln(0.5 + 1e-6) / (1 + 1e-6), rel=1e-12)  # count drops to 1


def test_normaliser_is_valid_count_not_weight_sum():
    outputs, batch, xi = make_case(seed=4)
    plain, _ = CrossEntropyLoss()(outputs, batch)
    doubled, _ = CrossEntropyLoss(penalty=StubPenalty({s: torch.full_like(v, 2.0) for s, v in xi.items()}))(
        outputs, batch
    )
    torch.testing.assert_close(doubled, 2 * plain, rtol=1e-14, atol=0)


def test_batch_mean_of_per_sample_means():
    outputs, batch, _ = make_case(seed=5, batch=3)
    counts = batch["mask"]["stage3"].flatten(1).sum(1)
    assert len(set(counts.tolist())) > 1  # uneven valid counts: the two reductions must differ
    per_sample, _ = CrossEntropyLoss()(outputs, batch)
    pooled, _ = CrossEntropyLoss(reduction="pooled")(outputs, batch)
    assert abs(per_sample.item() - pooled.item()) > 1e-3
    # per-sample = mean over b of the single-sample losses
    singles = []
    for b in range(3):
        out_b = {s: {k: v[b : b + 1] for k, v in o.items()} for s, o in outputs.items()}
        batch_b = {key: {s: v[b : b + 1] for s, v in d.items()} for key, d in batch.items()}
        singles.append(CrossEntropyLoss()(out_b, batch_b)[0])
        # batch of one: both reductions agree up to the 1e-6 in the count
        torch.testing.assert_close(
            singles[-1], CrossEntropyLoss(reduction="pooled")(out_b, batch_b)[0], rtol=1e-6, atol=0
        )
    torch.testing.assert_close(per_sample, torch.stack(singles).mean(), rtol=1e-14, atol=0)


# ----------------------------------------------------------------------------------------------------
# smooth-L1 regression


@pytest.mark.parametrize("beta", [1.0, 0.5, 0.0])
@pytest.mark.parametrize("reduction", ["pooled", "per_sample"])
def test_smooth_l1_matches_naive_loop(beta, reduction):
    outputs, batch, xi = make_case(seed=6)
    g = torch.Generator().manual_seed(7)
    for s in STAGES:  # a differentiable depth within a few units of the GT, so both smooth-L1 branches occur
        noise = 3 * torch.randn(batch["depth"][s].shape, generator=g, dtype=torch.float64)
        outputs[s]["depth"] = (batch["depth"][s] + noise).requires_grad_()
    weights = (0.5, 1.0, 2.0)
    total, logs = DepthRegressionLoss(weights, penalty=StubPenalty(xi), reduction=reduction, beta=beta)(
        outputs, batch
    )

    def stage_ref(s):
        return naive_smooth_l1(
            outputs[s]["depth"].detach(), batch["depth"][s], batch["mask"][s], xi[s], beta, reduction
        )

    for s in STAGES:
        assert logs[f"{s}/loss"].item() == pytest.approx(stage_ref(s), rel=1e-12)
    assert total.item() == pytest.approx(naive_total(stage_ref, weights), rel=1e-12)
    total.backward()
    assert outputs["stage3"]["depth"].grad is not None


def test_smooth_l1_pooled_equals_casmvsnet_form():
    outputs, batch, _ = make_case(seed=8)
    for s in STAGES:
        outputs[s]["depth"] = (
            batch["depth"][s]
            + torch.linspace(-3, 3, batch["depth"][s].numel()).view_as(batch["depth"][s]).double()
        ).requires_grad_()
    total, _ = DepthRegressionLoss((0.5, 1.0, 2.0))(outputs, batch)
    ref = sum(
        w
        * torch.nn.functional.smooth_l1_loss(
            outputs[s]["depth"][batch["mask"][s]], batch["depth"][s][batch["mask"][s]]
        )
        for s, w in zip(STAGES, (0.5, 1.0, 2.0), strict=True)
    )
    torch.testing.assert_close(total, ref, rtol=1e-14, atol=0)


# ----------------------------------------------------------------------------------------------------
# empty masks, bad input


@pytest.mark.parametrize(
    "make_loss", [lambda p: CrossEntropyLoss(penalty=p), lambda p: DepthRegressionLoss(penalty=p)]
)
def test_empty_masks_give_zero_loss_that_backpropagates(make_loss, caplog):
    outputs, batch, xi = make_case(seed=9)
    batch["mask"] = {s: torch.zeros_like(m) for s, m in batch["mask"].items()}
    for s in STAGES:
        outputs[s]["depth"] = outputs[s]["depth"] + 0 * outputs[s]["prob_volume"].sum(1)  # give it a graph
        outputs[s]["depth"].retain_grad()
    with caplog.at_level(logging.WARNING, logger="gcmvs.losses"):
        total, logs = make_loss(StubPenalty(xi))(outputs, batch)
    assert total.item() == 0.0 and total.requires_grad
    assert all(torch.isfinite(v).all() for v in logs.values())
    assert sum("no valid pixels" in r.message for r in caplog.records) == 3
    total.backward()
    grad = outputs["stage1"]["logits"].grad
    assert grad is not None and torch.equal(grad, torch.zeros_like(grad))


def test_one_empty_sample_adds_zero_to_the_batch_mean(caplog):
    outputs, batch, _ = make_case(seed=10)
    batch["mask"]["stage2"][1] = False
    with caplog.at_level(logging.WARNING, logger="gcmvs.losses"):
        _, logs = CrossEntropyLoss()(outputs, batch)
    ref = naive_ce(outputs["stage2"], batch["depth"]["stage2"], batch["mask"]["stage2"], None)
    assert logs["stage2/loss"].item() == pytest.approx(ref, rel=1e-12)
    assert any("1 of 2 samples" in r.message and "stage2" in r.message for r in caplog.records)


def test_invalid_gt_masked_out_does_not_poison_the_loss():
    # garbage (NaN) probabilities at invalid pixels are selected away, not multiplied by 0
    outputs, batch, _ = make_case(seed=11)
    ref, _ = CrossEntropyLoss()(outputs, batch)
    for s in STAGES:
        prob = outputs[s]["prob_volume"].detach().clone()
        prob[~batch["mask"][s].unsqueeze(1).expand_as(prob)] = float("nan")
        outputs[s]["prob_volume"] = prob
    got, _ = CrossEntropyLoss()(outputs, batch)
    torch.testing.assert_close(got, ref.detach(), rtol=0, atol=0)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_gt_raises(bad):
    outputs, batch, _ = make_case(seed=12)
    batch["depth"]["stage2"][0, 1, 1] = bad
    with pytest.raises(ValueError, match=r"batch\['depth'\]\['stage2'\] has 1 non-finite"):
        CrossEntropyLoss()(outputs, batch)


def test_non_finite_penalty_raises():
    outputs, batch, xi = make_case(seed=13)
    xi["stage3"][1, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="GC penalty at stage3 has 1 non-finite"):
        CrossEntropyLoss(penalty=StubPenalty(xi))(outputs, batch)


def test_bad_shapes_and_missing_keys_raise_clearly():
    outputs, batch, xi = make_case(seed=14)
    with pytest.raises(KeyError, match="outputs has no 'stage3'"):
        CrossEntropyLoss()({s: outputs[s] for s in ("stage1", "stage2")}, batch)
    with pytest.raises(KeyError, match="has no 'prob_volume'"):
        CrossEntropyLoss()({**outputs, "stage1": {"depth": outputs["stage1"]["depth"]}}, batch)
    bad = {**batch, "mask": {**batch["mask"], "stage2": batch["mask"]["stage2"][:, :-1]}}
    with pytest.raises(ValueError, match=r"batch\['mask'\]\['stage2'\] has shape"):
        CrossEntropyLoss()(outputs, bad)
    wrong = {**xi, "stage1": xi["stage1"][:1]}
    with pytest.raises(ValueError, match="GC penalty at stage1 has shape"):
        CrossEntropyLoss(penalty=StubPenalty(wrong))(outputs, batch)
    short = {
        **outputs,
        "stage1": {**outputs["stage1"], "depth_values": outputs["stage1"]["depth_values"][:, :2]},
    }
    with pytest.raises(ValueError, match="depth_values has shape"):
        CrossEntropyLoss()(short, batch)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"stage_weights": []}, "stage_weights"),
        ({"stage_weights": [1.0, -1.0]}, "stage_weights"),
        ({"reduction": "sum"}, "reduction"),
        ({"gamma": -1.0}, "gamma"),
        ({"out_of_range": "clip"}, "out_of_range"),
    ],
)
def test_bad_options_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CrossEntropyLoss(**kwargs)


def test_smooth_l1_on_a_winner_take_all_depth_is_an_error():
    outputs, batch, _ = make_case(seed=8)  # WTA depth (no gradient) beside a trainable probability volume
    with pytest.raises(ValueError, match="differentiable depth"):
        DepthRegressionLoss()(outputs, batch)
    with torch.no_grad():  # evaluation: no gradient anywhere, nothing to complain about
        total, _ = DepthRegressionLoss()(outputs, batch)
    assert torch.isfinite(total)


def test_bad_regression_options_raise():
    with pytest.raises(ValueError, match="beta"):
        DepthRegressionLoss(beta=-0.1)
    with pytest.raises(TypeError, match="penalty must be callable"):
        DepthRegressionLoss(penalty=2.0)


# ----------------------------------------------------------------------------------------------------
# gradients


def test_penalty_has_no_gradient_and_scales_the_prob_gradient_exactly():
    outputs, batch, xi = make_case(seed=15)
    probs = {s: outputs[s]["prob_volume"].detach().clone().requires_grad_() for s in STAGES}
    for s in STAGES:
        outputs[s]["prob_volume"] = probs[s]
    plain, _ = CrossEntropyLoss()(outputs, batch)
    grads_plain = torch.autograd.grad(plain, [probs[s] for s in STAGES])

    stub = StubPenalty(xi, requires_grad=True)
    weighted, _ = CrossEntropyLoss(penalty=stub)(outputs, batch)
    weighted.backward()
    for s, g_plain in zip(STAGES, grads_plain, strict=True):
        assert g_plain.abs().sum() > 0
        torch.testing.assert_close(probs[s].grad, xi[s].unsqueeze(1) * g_plain, rtol=1e-14, atol=0)
        assert stub.xi[s].grad is None  # ξp is detached inside the loss
    # the penalty saw the detached stage depth, stage by stage
    assert [c[0] for c in stub.calls] == list(STAGES)
    assert not any(c[1].requires_grad or c[2] for c in stub.calls)


def test_focal_gradcheck():
    g = torch.Generator().manual_seed(16)
    logits = torch.randn(1, 4, 2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    index = torch.randint(0, 4, (1, 2, 3), generator=g)

    def fn(x):
        return focal_cross_entropy(x.softmax(1), index, gamma=2.0)

    assert torch.autograd.gradcheck(fn, (logits,))


# ----------------------------------------------------------------------------------------------------
# logs


def test_logs_epe_penalty_and_stats():
    outputs, batch, xi = make_case(seed=17)
    stub = StubPenalty(xi)
    _, logs = CrossEntropyLoss(penalty=stub)(outputs, batch)
    for s in STAGES:
        depth, gt, mask = outputs[s]["depth"], batch["depth"][s], batch["mask"][s]
        epe = naive_stage(
            lambda b, y, x, d=depth, t=gt: abs(float(d[b, y, x]) - float(t[b, y, x])),
            mask,
            None,
            "per_sample",
        )
        assert logs[f"{s}/epe"].item() == pytest.approx(epe, rel=1e-12)
        # reference geo_weights: mean_b(Σ mask·ξ / (Σ mask + 1e-6))
        ref = naive_stage(lambda b, y, x, p=xi[s]: float(p[b, y, x]), mask, None, "per_sample")
        assert logs[f"{s}/mean_penalty"].item() == pytest.approx(ref, rel=1e-12)
        assert logs[f"{s}/gc_frac_inconsistent"].item() == pytest.approx((xi[s] > 1).double().mean().item())
    assert torch.equal(logs["mean_penalty"], logs["stage3/mean_penalty"])
    assert 1.0 <= logs["mean_penalty"].item() <= 3.0
    assert all(not v.requires_grad and v.dim() == 0 for v in logs.values())
    _, no_gc = CrossEntropyLoss()(outputs, batch)
    assert "mean_penalty" not in no_gc and not any("gc_" in k for k in no_gc)


# ----------------------------------------------------------------------------------------------------
# dtype, device, config


def test_half_and_float32_inputs_are_computed_in_float32():
    outputs, batch, xi = make_case(seed=18)
    ref, _ = CrossEntropyLoss(penalty=StubPenalty(xi))(outputs, batch)
    # Error model: the float64 reference against the same loss from float32 (eps ≈ 1.19e-7) or float16 (eps ≈
    # 9.8e-4) probabilities: the log of a probability p rounded by eps/2 moves by eps/2 (relative), and the
    # float32 means over ~10^3 pixels add ≲ log2(n)·eps: ~1.5e-6 for float32 (1e-5 allowed) and ~5e-4 per
    # pixel for float16, ~1e-2 at the worst small probabilities (2e-2 allowed).
    for dtype, rel in ((torch.float32, 1e-5), (torch.float16, 2e-2)):
        # AMP gives a half-precision probability volume; hypotheses stay float32
        low = {
            s: {k: v.detach().to(dtype if k == "prob_volume" else torch.float32) for k, v in o.items()}
            for s, o in outputs.items()
        }
        low_batch = {"depth": {s: v.float() for s, v in batch["depth"].items()}, "mask": batch["mask"]}
        total, _ = CrossEntropyLoss(penalty=StubPenalty({s: v.float() for s, v in xi.items()}))(
            low, low_batch
        )
        assert total.dtype == torch.float32
        assert total.item() == pytest.approx(ref.item(), rel=rel)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    outputs, batch, xi = make_case(seed=19)
    cpu, cpu_logs = CrossEntropyLoss(penalty=StubPenalty(xi), gamma=2.0)(outputs, batch)
    to = {s: {k: v.detach().cuda() for k, v in o.items()} for s, o in outputs.items()}
    batch_cuda = {key: {s: v.cuda() for s, v in d.items()} for key, d in batch.items()}
    gpu, gpu_logs = CrossEntropyLoss(penalty=StubPenalty({s: v.cuda() for s, v in xi.items()}), gamma=2.0)(
        to, batch_cuda
    )
    assert gpu.device.type == "cuda"
    torch.testing.assert_close(gpu.cpu(), cpu.detach(), rtol=1e-12, atol=0)
    for k, v in cpu_logs.items():
        torch.testing.assert_close(gpu_logs[k].cpu(), v, rtol=1e-12, atol=0)


@pytest.mark.parametrize(
    "name, cls, attrs",
    [
        (
            "ce",
            CrossEntropyLoss,
            {
                "gamma": 0.0,
                "out_of_range": "snap",
                "reduction": "per_sample",
                "stage_weights": (1.0, 1.0, 2.0),
            },
        ),
        ("focal", CrossEntropyLoss, {"gamma": 2.0, "out_of_range": "snap", "reduction": "per_sample"}),
        (
            "smooth_l1",
            DepthRegressionLoss,
            {"beta": 1.0, "reduction": "pooled", "stage_weights": (0.5, 1.0, 2.0)},
        ),
    ],
)
def test_configs_instantiate(name, cls, attrs):
    cfg = OmegaConf.load(CONF / f"{name}.yaml")
    loss_fn = instantiate(cfg)
    assert type(loss_fn) is cls and loss_fn.penalty is None
    for key, value in attrs.items():
        assert getattr(loss_fn, key) == value
    outputs, batch, xi = make_case(seed=20)
    if cls is DepthRegressionLoss:  # regression needs a differentiable (soft-argmin) depth
        for out in outputs.values():
            out["depth"] = (out["prob_volume"] * out["depth_values"]).sum(1)
    stub = StubPenalty(xi)
    with_gc = instantiate(cfg, penalty=stub)
    total, logs = with_gc(outputs, batch)
    assert torch.isfinite(total) and "mean_penalty" in logs and len(stub.calls) == 3


# ----------------------------------------------------------------------------------------------------
# integration with the real GC penalty


def test_real_gc_penalty_weights_the_loss():
    """Identity poses: source GT equal to the estimate is consistent, twice the estimate is not (RDD = 1)."""
    num_views, full = 4, (16, 20)
    g = torch.Generator().manual_seed(21)
    outputs, depth_gt, mask, src_depths = {}, {}, {}, {}
    for k, (stage, d) in enumerate(zip(STAGES, PLANES, strict=True)):
        h, w = full[0] >> (2 - k), full[1] >> (2 - k)
        hyp = (500 + 3 * torch.arange(d, dtype=torch.float64)).view(1, d, 1, 1).expand(2, d, h, w)
        prob = torch.randn(2, d, h, w, generator=g, dtype=torch.float64).softmax(1)
        wta = hyp.gather(1, prob.argmax(1, keepdim=True)).squeeze(1)
        outputs[stage] = {"depth": wta, "prob_volume": prob, "depth_values": hyp}
        depth_gt[stage] = 500 + 3 * d * torch.rand(2, h, w, generator=g, dtype=torch.float64)
        mask[stage] = torch.rand(2, h, w, generator=g) < 0.7
        # views 0, 1 agree with the estimate, views 2, 3 see twice its depth
        src_depths[stage] = torch.stack([wta, wta, 2 * wta, 2 * wta], dim=1)
    K = torch.tensor([[20.0, 0, 10], [0, 20, 8], [0, 0, 1]], dtype=torch.float64)
    batch = {
        "depth": depth_gt,
        "mask": mask,
        "src_depths": src_depths,
        "intrinsics": K.expand(2, num_views + 1, 3, 3),
        "extrinsics": torch.eye(4, dtype=torch.float64).expand(2, num_views + 1, 4, 4),
    }
    gc = GCPenalty(num_gc_views=num_views, max_penalty=3.0)
    plain, _ = CrossEntropyLoss()(outputs, batch)
    weighted, logs = CrossEntropyLoss(penalty=gc)(outputs, batch)
    # two of four views inconsistent: ξp = 1 + (3 − 1)·2/4 = 2 everywhere
    torch.testing.assert_close(weighted, 2 * plain, rtol=1e-12, atol=0)
    assert logs["mean_penalty"].item() == pytest.approx(2.0, rel=1e-6)
    assert logs["stage2/gc_inconsistent_frac"].item() == pytest.approx(0.5)
