# @package _global_
# Table 6 row: CasMVSNet + Other (the paper's §3.4: deformable-convolution FPN, GroupNorm + weight
# standardisation), no GC
defaults:
  - override /model: casmvsnet
  - override /loss: smooth_l1
  - override /gc: "off"

# CasMVSNet's schedule (its train.py defaults): 16 epochs, lr 1e-3 halved after epochs 10, 12, 14, no weight decay.
trainer:
  max_epochs: 16
module:
  lr: 1.0e-3
  weight_decay: 0.0
  lr_milestones: [10, 12, 14]
  lr_gamma: 0.5
model:
  feature: deformable
  norm: gn_ws
