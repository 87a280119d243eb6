# @package _global_
# Seconds per job on CPU: the training half of every DTU table's tiny variant (`python -m gcmvs.experiments
# run TABLE --tiny`), on the default synthetic DTU scans: N = 2, M = 2, 8 planes per stage, 1 step, one
# validation batch. Sweeps still override what they vary (M, thresholds, pipelines).
defaults:
  - override /data: synthetic
  - override /trainer: cpu

tags: [tiny]
data: {num_views_net: 2, batch_size: 1, num_workers: 0, val_views: net}
gc: {num_gc_views: 2}
model: {ndepths: [8, 8, 8]}
trainer: {max_epochs: 1, limit_train_batches: 1, limit_val_batches: 1, num_sanity_val_steps: 0,
          log_every_n_steps: 1, enable_model_summary: false, enable_progress_bar: false}
callbacks: {steps: {every_n_train_steps: 1}, progress: null, figures: null}
module: {warmup_iters: 1, lr_milestones: [1]}
