# @package _global_
# Table 6 row: GC-MVSNet (the paper). Schedule: the experiment's (dtu_ablation: 16 epochs, lr 1e-3 halved after
# epochs 8 and 12; its first 9 epochs are the paper's DTU training, dtu_m8).
defaults:
  - override /model: gcmvsnet
  - override /loss: ce
  - override /gc: default
