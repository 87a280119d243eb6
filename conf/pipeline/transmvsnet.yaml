# @package _global_
# Table 6 row: TransMVSNet (focal loss), no GC
defaults:
  - override /model: transmvsnet
  - override /loss: focal
  - override /gc: "off"

# TransMVSNet's schedule (its scripts/train.sh): 16 epochs, lr 1e-3 halved after epochs 6, 8, 12, weight decay 1e-4.
trainer:
  max_epochs: 16
module:
  lr: 1.0e-3
  weight_decay: 1.0e-4
  lr_milestones: [6, 8, 12]
  lr_gamma: 0.5
