# @package _global_
# Table 6 row: CasMVSNet + GC (nothing else of the original pipeline changed)
defaults:
  - override /model: casmvsnet
  - override /loss: smooth_l1
  - override /gc: default

# CasMVSNet's schedule (its train.py defaults): 16 epochs, lr 1e-3 halved after epochs 10, 12, 14, no weight decay.
trainer:
  max_epochs: 16
module:
  lr: 1.0e-3
  weight_decay: 0.0
  lr_milestones: [10, 12, 14]
  lr_gamma: 0.5
