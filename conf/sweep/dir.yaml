# @package _global_
# Supplement, DIR table: test-time depth-interval ratios of stages 1/2/3 (stage 1's has no effect), one trained
# checkpoint, no training: `python -m gcmvs.experiments run dir evaluation.ckpt_path=CKPT ...` (5 jobs).
# Only for gcmvs.experiments.job (the key belongs to its evaluation group, conf/evaluation/).
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      evaluation.depth_interval_ratios: "[1.6,0.7,0.3],[2.0,0.8,0.4],[1.6,0.8,0.4],[1.6,0.6,0.2],[1.6,0.5,0.25]"
