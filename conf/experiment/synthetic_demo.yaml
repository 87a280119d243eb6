# @package _global_
# What `make demo` trains: GC-MVSNet (deformable features) with the paper's GC penalty on the synthetic
# DTU-layout scans, CPU-sized (about two minutes on 2 cores): 128x160 images, M = 4, 4 short epochs with a
# cheap validation after each, so the error can be seen to fall. Where the CPU time goes instead of the
# reference's settings (issue 18): N = 2 in training (each view costs a deformable feature pass, ~1/4 of a
# step; 2 views still match, and inference uses the test preset's 5), so 52 steps fit where 40 did; 48
# planes at stage 1 (the paper's; stage 1 is the cheap 32x40 one) so that its planes are 11 mm apart rather
# than 17 and stage 2's 16 planes start near the surface; 2 validation batches instead of 4.
defaults:
  - override /data: synthetic
  - override /trainer: cpu

tags: [demo]
data:
  num_views_net: 2
  batch_size: 1
  num_workers: 1
  val_views: net
gc:
  num_gc_views: 4
model:
  ndepths: [48, 16, 8]
trainer:
  max_epochs: 4
  limit_train_batches: 13
  limit_val_batches: 2
  num_sanity_val_steps: 0
  log_every_n_steps: 4
callbacks:
  steps:
    every_n_train_steps: 13
module:
  lr: 1.0e-3
  warmup_iters: 5
  lr_milestones: [3]
