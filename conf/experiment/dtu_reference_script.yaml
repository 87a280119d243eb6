# @package _global_
# What the reference repository's train.sh runs: N = 3 network views, M = 8 GC views, ξp in [1, 3]
# (avg_weight_gap "0.2"), batch 1, 36 epochs, lr 1e-3 halved after epochs 8, 12, 16, 20 ("8,12,16,20:2"),
# weight decay 1e-4, stage weights 1/1/2. It does NOT reproduce the released checkpoint: the folder of that
# checkpoint in the reference's test_dtu.sh, def_8S_InConsAvg12_b3_DI284_G7, reads M = 8, ξp in [1, 2], batch 3,
# DIR 2.0/0.8/0.4 — the paper's setting, +experiment=dtu_m8. The test script loads the checkpoint after the
# 10th epoch (model_000009.ckpt = checkpoints/epoch009.ckpt here).
defaults:
  - override /data: dtu
  - override /trainer: gpu

data:
  num_views_net: 3
  batch_size: 1
  num_workers: 8
gc:
  max_penalty: 3.0
trainer:
  max_epochs: 36
callbacks:
  steps:
    every_n_train_steps: 2000
module:
  lr: 1.0e-3
  weight_decay: 1.0e-4
  lr_milestones: [8, 12, 16, 20]
  lr_gamma: 0.5
