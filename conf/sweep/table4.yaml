# @package _global_
# Paper Table 4 (WACV camera-ready: Table 5): number of GC source views M = 4 ... 10; N = 5, ξp in [1, 2],
# 16 epochs (experiment dtu_ablation), each scored: the best is the row's optimal epoch.
# The DataModule loads the ground truth of M source views (data.num_gc_views follows gc.num_gc_views).
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      gc.num_gc_views: range(4,11)
