# @package _global_
# What `make demo` trains: GC-MVSNet with the paper's GC penalty on the synthetic DTU-layout scans, CPU-sized
# (training about three minutes on 2 cores): 128x160 images, N = 3, M = 4, 32/16/8 planes, 4 short epochs with a
# validation after each (with the N training views, to keep it short), so the error can be seen to fall.
defaults:
  - override /data: synthetic
  - override /trainer: cpu

tags: [demo]
data:
  num_views_net: 3
  batch_size: 1
  num_workers: 1
  val_views: net
gc:
  num_gc_views: 4
model:
  ndepths: [32, 16, 8]
trainer:
  max_epochs: 4
  limit_train_batches: 10
  limit_val_batches: 4
  num_sanity_val_steps: 0
  log_every_n_steps: 4
callbacks:
  steps:
    every_n_train_steps: 10
module:
  lr: 1.0e-3
  warmup_iters: 10
  lr_milestones: [3]
