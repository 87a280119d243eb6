# @package _global_
# Paper Table 3 (WACV camera-ready: Table 4): range of the GC penalty, ξp in [1, 3] vs [1, 2] (the paper's order);
# M = 8, N = 5, 16 epochs (experiment dtu_ablation), each epoch scored.
# `python -m gcmvs.experiments run table3 data.root=... protocol.scenes_root=... protocol.gt_root=...` (2 jobs).
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      gc.max_penalty: 3,2
