# @package _global_
# Table 6 row: TransMVSNet-B + Other = GC-MVSNet without the GC penalty (the same network and schedule as the
# GC-MVSNet row, so the two differ by GC alone). Schedule: the experiment's (dtu_ablation).
defaults:
  - override /model: gcmvsnet
  - override /loss: ce
  - override /gc: "off"
