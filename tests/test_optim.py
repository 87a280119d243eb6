"""The reference learning-rate schedule: warm-up 1/3 -> 1 over 500 iterations, multi-step decay per
iteration."""

import pytest
import torch

from gcmvs.lit.optim import lr_factor, warmup_multistep


def reference_factor(
    it: int, milestones_iters: list[int], gamma: float, warmup_iters: int, warmup: float
) -> float:
    """WarmupMultiStepLR as the reference computes it, written out step by step."""
    factor = 1.0
    if it < warmup_iters:
        alpha = float(it) / warmup_iters
        factor = warmup * (1 - alpha) + alpha
    passed = 0
    for m in milestones_iters:
        if it >= m:
            passed += 1
    return factor * gamma**passed


@pytest.mark.parametrize(
    ("steps_per_epoch", "milestones", "gamma"),
    [(100, [8, 12, 16, 20], 0.5), (3, [1.5], 0.1), (1000, [8], 0.5)],
)
def test_scheduler_matches_the_reference_every_iteration(steps_per_epoch, milestones, gamma):
    param = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.Adam([param], lr=1e-3)
    sched = warmup_multistep(opt, steps_per_epoch, milestones, gamma, warmup_iters=500, warmup_factor=1 / 3)
    iters = [round(m * steps_per_epoch) for m in milestones]
    for it in range(max(iters) + 50):
        assert opt.param_groups[0]["lr"] == pytest.approx(
            1e-3 * reference_factor(it, iters, gamma, 500, 1 / 3), rel=1e-12
        ), it
        opt.step()
        sched.step()


def test_known_values():
    assert lr_factor(0, [100], 0.5, 500, 1 / 3) == pytest.approx(1 / 3)
    assert lr_factor(250, [1000], 0.5, 500, 1 / 3) == pytest.approx(2 / 3)
    assert lr_factor(500, [1000], 0.5, 500, 1 / 3) == 1.0
    assert lr_factor(1000, [1000], 0.5, 500, 1 / 3) == 0.5  # the milestone step itself is decayed
    assert lr_factor(5, [10], 0.5, 0, 1 / 3) == 1.0  # no warm-up


def test_resumed_scheduler_continues_exactly():
    def make():
        p = torch.nn.Parameter(torch.zeros(1))
        o = torch.optim.Adam([p], lr=1e-3)
        return o, warmup_multistep(o, 10, [2, 4], 0.5, warmup_iters=7)

    opt, sched = make()
    for _ in range(13):
        opt.step()
        sched.step()
    state = sched.state_dict()
    opt2, sched2 = make()
    sched2.load_state_dict(state)
    opt2.param_groups[0]["lr"] = sched2.get_last_lr()[0]
    for _ in range(20):
        opt.step()
        sched.step()
        opt2.step()
        sched2.step()
        assert opt2.param_groups[0]["lr"] == opt.param_groups[0]["lr"]


@pytest.mark.parametrize(
    "kwargs", [{"steps_per_epoch": 0}, {"milestones": [3, 1]}, {"gamma": 0}, {"warmup_factor": 0}]
)
def test_bad_arguments(kwargs):
    args = {"steps_per_epoch": 10, "milestones": [1], "gamma": 0.5, **kwargs}
    opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))])
    with pytest.raises(ValueError, match="warmup_multistep"):
        warmup_multistep(opt, **args)
