# @package _global_
# The training half of the BlendedMVS / Tanks-and-Temples tables' tiny variants: synthetic BlendedMVS scenes,
# N = 3, M = 2, 8 planes per stage, 1 step, one validation batch, from random weights.
defaults:
  - override /data: synthetic_blendedmvs
  - override /trainer: cpu

tags: [tiny]
monitor: val/epe_intervals
data: {num_views_net: 3, batch_size: 1, num_workers: 0}
gc: {num_gc_views: 2}
model: {ndepths: [8, 8, 8], per_sample_range: true}
trainer: {max_epochs: 1, limit_train_batches: 1, limit_val_batches: 1, num_sanity_val_steps: 0,
          log_every_n_steps: 1, enable_model_summary: false, enable_progress_bar: false}
callbacks: {steps: {every_n_train_steps: 1}, progress: null, figures: null}
module: {warmup_iters: 1, lr_milestones: [1]}
