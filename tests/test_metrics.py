"""Depth / interval error metrics against a naive float64 reference with explicit loops over pixels.

Float comparisons (error model): float64 results against float64 references round ~10–10³ times at
eps ≈ 2.2e-16 relative to O(1)–O(10³) magnitudes, ≲ 1e-13 relative, below the 1e-12 … 1e-9 tolerances
used; float32 comparisons carry their own comment.
The hand-computed cases (``pytest.approx`` defaults, rel 1e-6) are means of a few exactly representable
float32 terms: ≤ a few roundings of 6e-8."""

import math

import numpy as np
import pytest
import torch

from gcmvs.metrics import DepthErrorMetric, IntervalErrorMetric

DTU_THRESHOLDS = (2.0, 4.0, 8.0, 14.0, 20.0)
BLENDED_THRESHOLDS = (1.0, 3.0)
DTU_KEYS = [
    "abs_err_mm",
    "pct_err_above_2mm",
    "pct_err_above_4mm",
    "pct_err_above_8mm",
    "pct_err_above_14mm",
    "pct_err_above_20mm",
]
BLENDED_KEYS = ["epe_intervals", "e1_pct_above_1_interval", "e3_pct_above_3_intervals"]
# (B, H, W) of the successive update calls: different batch and image sizes
SIZES = [(3, 5, 7), (1, 4, 6), (2, 6, 5), (4, 3, 4)]


def make_batches(thresholds, seed=0, sizes=SIZES, interval_ties=False):
    """Batches (pred, gt, mask, depth_interval) in float64 with exact threshold ties and one empty image.

    gt is on a 1/16 grid and the intervals are multiples of 1/16 so that ``pred - gt`` equals
    ``t`` (or ``t * interval`` with ``interval_ties``) exactly for the tied pixels; pred is inf on some
    unscored pixels, which must not leak into the sums.
    """
    gen = torch.Generator().manual_seed(seed)
    batches = []
    for i, (b, h, w) in enumerate(sizes):
        gt = torch.round((400.0 + 500.0 * torch.rand(b, h, w, generator=gen, dtype=torch.float64)) * 16) / 16
        interval = torch.randint(4, 48, (b,), generator=gen).to(torch.float64) / 16  # 0.25 .. 2.9375
        noise = 12.0 * torch.randn(b, h, w, generator=gen, dtype=torch.float64)
        if interval_ties:
            noise = noise * interval[:, None, None] / 4
        t = torch.tensor(thresholds, dtype=torch.float64)
        tie = t[torch.randint(len(thresholds), (b, h, w), generator=gen)]
        if interval_ties:
            tie = tie * interval[:, None, None]
        sign = torch.where(torch.rand(b, h, w, generator=gen) < 0.5, -1.0, 1.0).to(torch.float64)
        tied = torch.rand(b, h, w, generator=gen) < 0.3
        pred = gt + torch.where(tied, sign * tie, noise)
        mask = torch.rand(b, h, w, generator=gen) < 0.7
        if i == 1:
            mask[0] = False  # an image with nothing to score
        pred = torch.where(~mask & (torch.rand(b, h, w, generator=gen) < 0.3), math.inf, pred)
        batches.append((pred, gt, mask, interval))
    return batches


def naive(batches, thresholds, reduction, intervals=False):
    """Reference: [mean error, pct above t...] with Python loops over images and pixels, in float64."""
    n_t = len(thresholds)
    img_mean, img_over, n_img = 0.0, [0.0] * n_t, 0
    pix_err, pix_over, n_pix = 0.0, [0] * n_t, 0
    for pred, gt, mask, interval in batches:
        pred, gt, mask, interval = (
            np.asarray(x.to(torch.float64) if x.is_floating_point() else x)
            for x in (pred, gt, mask, interval)
        )
        for b in range(pred.shape[0]):
            errs = []
            for y in range(pred.shape[1]):
                for x in range(pred.shape[2]):
                    if mask[b, y, x]:
                        e = abs(float(pred[b, y, x]) - float(gt[b, y, x]))
                        errs.append(e / float(interval[b]) if intervals else e)
            over = [sum(1 for e in errs if e > t) for t in thresholds]
            pix_err += sum(errs)
            n_pix += len(errs)
            pix_over = [a + o for a, o in zip(pix_over, over, strict=True)]
            if errs:
                n_img += 1
                img_mean += sum(errs) / len(errs)
                img_over = [a + o / len(errs) for a, o in zip(img_over, over, strict=True)]
    mean, over, n = (img_mean, img_over, n_img) if reduction == "image" else (pix_err, pix_over, n_pix)
    if n == 0:
        return [math.nan] * (1 + n_t)
    return [mean / n] + [100.0 * o / n for o in over]


def values(out, keys):
    assert list(out) == keys
    for v in out.values():
        assert v.ndim == 0 and v.is_floating_point()
    return [float(out[k]) for k in keys]


def depth_update(metric, batches, dtype=None):
    for pred, gt, mask, _ in batches:
        metric.update(pred.to(dtype or pred.dtype), gt.to(dtype or gt.dtype), mask)


def interval_update(metric, batches, dtype=None):
    for pred, gt, mask, interval in batches:
        dt = dtype or pred.dtype
        metric.update(pred.to(dt), gt.to(dt), mask, interval.to(dt))


@pytest.mark.parametrize("reduction", ["image", "pixel"])
def test_depth_matches_naive(reduction):
    batches = make_batches(DTU_THRESHOLDS)
    metric = DepthErrorMetric(reduction=reduction)
    depth_update(metric, batches)
    expected = naive(batches, DTU_THRESHOLDS, reduction)
    got = values(metric.compute(), DTU_KEYS)
    assert all(math.isfinite(v) for v in got)
    assert got == pytest.approx(expected, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("reduction", ["image", "pixel"])
def test_interval_matches_naive(reduction):
    batches = make_batches(BLENDED_THRESHOLDS, seed=1, interval_ties=True)
    metric = IntervalErrorMetric(reduction=reduction)
    interval_update(metric, batches)
    expected = naive(batches, BLENDED_THRESHOLDS, reduction, intervals=True)
    got = values(metric.compute(), BLENDED_KEYS)
    assert got == pytest.approx(expected, rel=1e-12, abs=1e-12)
    # the scaling matters: ignoring the intervals gives other numbers
    assert got != pytest.approx(naive(batches, BLENDED_THRESHOLDS, reduction, intervals=False), rel=1e-3)


def test_ties_are_not_above_and_reductions_differ():
    # image 0: errors 2, 2, 3, 20 (one pixel unscored); image 1: one error 14; image 2: nothing scored
    gt = torch.full((3, 1, 5), 500.0)
    pred = gt.clone()
    pred[0, 0] += torch.tensor([2.0, -2.0, 3.0, 20.0, 100.0])
    pred[1, 0, 0] += 14.0
    mask = torch.zeros(3, 1, 5, dtype=torch.bool)
    mask[0, 0, :4] = True
    mask[1, 0, 0] = True
    image = DepthErrorMetric(reduction="image")
    pixel = DepthErrorMetric(reduction="pixel")
    for m in (image, pixel):
        m.update(pred, gt, mask)
    # per image: mean 27/4 and 14; > 2: 2/4 and 1; > 4: 1/4 and 1; > 8: 1/4, 1; > 14: 1/4, 0; > 20: 0, 0
    assert values(image.compute(), DTU_KEYS) == pytest.approx(
        [(27 / 4 + 14) / 2, 75.0, 62.5, 62.5, 12.5, 0.0]
    )
    assert values(pixel.compute(), DTU_KEYS) == pytest.approx([41 / 5, 60.0, 40.0, 40.0, 20.0, 0.0])


def test_interval_ties_and_scaling():
    gt = torch.full((2, 1, 3), 100.0)
    pred = gt + torch.tensor([[[0.5, 1.5, 2.0]], [[3.0, 0.0, 9.5]]])
    interval = torch.tensor([0.5, 1.0])  # errors in intervals: [1, 3, 4] and [3, 0, 9.5]
    mask = torch.ones(2, 1, 3, dtype=torch.bool)
    m = IntervalErrorMetric()
    m.update(pred, gt, mask, interval)
    assert values(m.compute(), BLENDED_KEYS) == pytest.approx(
        [(8 / 3 + 12.5 / 3) / 2, (2 / 3 + 2 / 3) / 2 * 100, (1 / 3 + 1 / 3) / 2 * 100]
    )


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
@pytest.mark.parametrize("reduction", ["image", "pixel"])
def test_low_precision_inputs(dtype, reduction):
    # the reference sees the same rounded values: the metric must score them exactly, in float64
    batches = [
        tuple(x.to(dtype).to(torch.float64) if x.is_floating_point() else x for x in batch)
        for batch in make_batches(DTU_THRESHOLDS, seed=2, interval_ties=True)
    ]
    depth = DepthErrorMetric(reduction=reduction)
    depth_update(depth, batches, dtype)
    assert values(depth.compute(), DTU_KEYS) == pytest.approx(
        naive(batches, DTU_THRESHOLDS, reduction), rel=1e-12, abs=1e-12
    )
    inter = IntervalErrorMetric(reduction=reduction)
    interval_update(inter, batches, dtype)
    assert values(inter.compute(), BLENDED_KEYS) == pytest.approx(
        naive(batches, BLENDED_THRESHOLDS, reduction, intervals=True), rel=1e-12, abs=1e-12
    )
    for m in (depth, inter):
        assert all(s.dtype == torch.float64 for s in m.metric_state.values())


@pytest.mark.parametrize("dtype, big", [(torch.float16, 2048.0), (torch.bfloat16, 256.0)])
def test_low_precision_error_is_exact(dtype, big):
    # |0.5 - big| = big - 0.5 is not representable in dtype: the difference must be taken in float64
    gt = torch.tensor([[[big, 512.0]]], dtype=dtype)
    pred = torch.tensor([[[0.5, 512.0]]], dtype=dtype)
    mask = torch.ones(1, 1, 2, dtype=torch.bool)
    m = DepthErrorMetric(thresholds=(big - 0.75, big - 0.25), reduction="pixel")
    m.update(pred, gt, mask)
    out = m.compute()
    assert float(out["abs_err_mm"]) == (big - 0.5) / 2
    assert [float(v) for k, v in out.items() if k != "abs_err_mm"] == [50.0, 0.0]


@pytest.mark.parametrize("reduction", ["image", "pixel"])
def test_reset(reduction):
    batches = make_batches(DTU_THRESHOLDS, seed=3)
    m = DepthErrorMetric(reduction=reduction)
    depth_update(m, batches[:2])
    before = values(m.compute(), DTU_KEYS)
    m.reset()
    assert all(float(s.abs().sum()) == 0.0 for s in m.metric_state.values())
    depth_update(m, batches[2:])
    expected = naive(batches[2:], DTU_THRESHOLDS, reduction)
    assert values(m.compute(), DTU_KEYS) == pytest.approx(expected, rel=1e-12)
    assert expected != pytest.approx(before)


@pytest.mark.parametrize("reduction", ["image", "pixel"])
def test_nan_when_nothing_scored(reduction):
    depth = DepthErrorMetric(reduction=reduction)
    inter = IntervalErrorMetric(reduction=reduction)
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert all(math.isnan(v) for v in values(depth.compute(), DTU_KEYS))
    depth.reset()
    gt = torch.full((2, 3, 4), 700.0)
    empty = torch.zeros(2, 3, 4, dtype=torch.bool)
    depth.update(gt + 5, gt, empty)
    inter.update(gt + 5, gt, empty, torch.ones(2))
    assert all(math.isnan(v) for v in values(depth.compute(), DTU_KEYS))
    assert all(math.isnan(v) for v in values(inter.compute(), BLENDED_KEYS))
    # empty updates add nothing: one scored pixel afterwards gives its own values
    one = empty.clone()
    one[1, 2, 3] = True
    depth.update(gt + 5, gt, one)
    assert values(depth.compute(), DTU_KEYS) == [5.0, 100.0, 100.0, 0.0, 0.0, 0.0]


# the emulated sync sets the states directly, so torchmetrics thinks update was never called
@pytest.mark.filterwarnings("ignore:The ``compute`` method of metric")
@pytest.mark.parametrize("reduction", ["image", "pixel"])
@pytest.mark.parametrize("kind", ["depth", "interval"])
def test_states_are_sum_reduced(reduction, kind):
    batches = make_batches(BLENDED_THRESHOLDS, seed=4, interval_ties=True)
    cls, update, keys = (
        (DepthErrorMetric, depth_update, DTU_KEYS)
        if kind == "depth"
        else (IntervalErrorMetric, interval_update, BLENDED_KEYS)
    )
    full, m1, m2, ddp = (cls(reduction=reduction) for _ in range(4))
    update(full, batches)
    update(m1, batches[:2])  # the empty image is on this "rank"
    update(m2, batches[2:])
    expected = values(full.compute(), keys)
    assert expected == pytest.approx(
        naive(batches, full.thresholds, reduction, intervals=kind == "interval"), rel=1e-12
    )
    # what a DDP sync does: gather each state from the ranks, stack, apply the state's reduction
    for name in ddp.metric_state:
        stacked = torch.stack([getattr(m1, name), getattr(m2, name)])
        setattr(ddp, name, ddp._reductions[name](stacked))
    assert values(ddp.compute(), keys) == pytest.approx(expected, rel=1e-12)
    m1.merge_state(m2)
    assert values(m1.compute(), keys) == pytest.approx(expected, rel=1e-12)
    # a mean-of-means per rank would not be right: the halves alone give other numbers
    assert values(m2.compute(), keys) != pytest.approx(expected, rel=1e-6)


def test_forward_returns_batch_values_and_accumulates():
    batches = make_batches(DTU_THRESHOLDS, seed=5)
    m = DepthErrorMetric()
    for i, (pred, gt, mask, _) in enumerate(batches):
        batch_out = m(pred, gt, mask)
        # batch 1 holds only the empty image: NaN for that batch, nothing added to the running sums
        assert values(batch_out, DTU_KEYS) == pytest.approx(
            naive([batches[i]], DTU_THRESHOLDS, "image"), rel=1e-12, nan_ok=True
        )
        assert all(math.isnan(v) for v in values(batch_out, DTU_KEYS)) == (i == 1)
    assert values(m.compute(), DTU_KEYS) == pytest.approx(naive(batches, DTU_THRESHOLDS, "image"), rel=1e-12)


def test_attributes_states_and_keys():
    m = DepthErrorMetric()
    assert (m.full_state_update, m.is_differentiable, m.higher_is_better) == (False, False, False)
    assert set(m.metric_state) == {"sum_abs", "sum_over", "n_images"}
    assert m.sum_over.shape == (5,)
    p = IntervalErrorMetric(reduction="pixel")
    assert set(p.metric_state) == {"err_sum", "over_count", "pixel_count"}
    assert p.over_count.shape == (2,)
    custom = DepthErrorMetric(thresholds=(0.5, 10), unit="m", reduction="pixel")
    gt = torch.zeros(1, 1, 2)
    custom.update(gt + torch.tensor([[[1.0, 20.0]]]), gt, torch.ones(1, 1, 2, dtype=torch.bool))
    assert custom.compute() == {
        "abs_err_m": pytest.approx(10.5),
        "pct_err_above_0.5m": pytest.approx(100.0),
        "pct_err_above_10m": pytest.approx(50.0),
    }
    one = IntervalErrorMetric(thresholds=(1, 2.5))
    one.update(gt + 2, gt, torch.ones(1, 1, 2, dtype=torch.bool), torch.ones(1))
    assert list(one.compute()) == ["epe_intervals", "e1_pct_above_1_interval", "e2.5_pct_above_2.5_intervals"]


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: DepthErrorMetric(thresholds=()), "DepthErrorMetric: thresholds must not be empty"),
        (lambda: DepthErrorMetric(thresholds=(2.0, -1.0)), "DepthErrorMetric: thresholds must be positive"),
        (lambda: IntervalErrorMetric(thresholds=(0.0,)), "IntervalErrorMetric: thresholds must be positive"),
        (lambda: DepthErrorMetric(thresholds=(math.nan,)), "thresholds must be positive and finite"),
        (lambda: DepthErrorMetric(thresholds=2.0), "DepthErrorMetric: thresholds must be a sequence"),
        (lambda: DepthErrorMetric(thresholds=(2, 2.0)), "DepthErrorMetric: thresholds must be distinct"),
        (lambda: DepthErrorMetric(reduction="mean"), "DepthErrorMetric: reduction must be one of"),
        (lambda: IntervalErrorMetric(reduction="sum"), "IntervalErrorMetric: reduction must be one of"),
        (lambda: DepthErrorMetric(unit=""), "DepthErrorMetric: unit must be a non-empty string"),
    ],
)
def test_bad_constructor_args(make, match):
    with pytest.raises(ValueError, match=match):
        make()


X = torch.ones(2, 3, 4)
M = torch.ones(2, 3, 4, dtype=torch.bool)


@pytest.mark.parametrize(
    "args, match",
    [
        ((X, torch.ones(2, 3, 5), M), r"pred \(2, 3, 4\), gt \(2, 3, 5\) and mask \(2, 3, 4\) must have"),
        ((X, X, M[:1]), "must have the same shape"),
        ((X[0], X[0], M[0]), r"pred must be \[B, H, W\], got shape \(3, 4\)"),
        ((X, X, M.float()), "mask must be bool, got torch.float32"),
        ((X.long(), X, M), "pred must be floating point"),
        ((X, X.int(), M), "gt must be floating point"),
        ((X.numpy(), X, M), "pred must be a tensor"),
    ],
)
def test_bad_update_inputs(args, match):
    with pytest.raises(ValueError, match="DepthErrorMetric: .*" + match):
        DepthErrorMetric().update(*args)
    with pytest.raises(ValueError, match="IntervalErrorMetric: .*" + match):
        IntervalErrorMetric().update(*args, torch.ones(2))


@pytest.mark.parametrize(
    "interval, match",
    [
        (torch.ones(3), r"depth_interval must be \[B\] = \[2\], got shape \(3,\)"),
        (torch.ones(2, 1), r"depth_interval must be \[B\] = \[2\], got shape \(2, 1\)"),
        (torch.ones(()), r"depth_interval must be \[B\]"),
        (torch.ones(2, dtype=torch.long), "depth_interval must be floating point"),
        (1.0, "depth_interval must be a tensor"),
    ],
)
def test_bad_depth_interval(interval, match):
    m = IntervalErrorMetric()
    with pytest.raises(ValueError, match="IntervalErrorMetric: " + match):
        m.update(X, X, M, interval)
    assert float(m.n_images) == 0.0  # nothing accumulated by the rejected call
