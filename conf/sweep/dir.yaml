# @package _global_
# Supplement, DIR table: test-time depth-interval ratios of stages 1/2/3 (stage 1's has no effect) of one
# ξp in [1, 3] checkpoint (trained with gc.max_penalty=3, as the paper's), no training:
# `python -m gcmvs.experiments run dir protocol.ckpt_path=CKPT ...` (4 jobs, the paper's four rows).
# Only for gcmvs.experiments.job (the key belongs to its protocol group, conf/protocol/).
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      protocol.depth_interval_ratios: "[2.0,0.8,0.4],[2.0,0.7,0.35],[2.0,0.7,0.3],[1.6,0.7,0.3]"
