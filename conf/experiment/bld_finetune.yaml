# @package _global_
# BlendedMVS fine-tune (paper §4.1): low-res 576x768 images, N = 5, M = 8, 128 planes, 10 epochs, lr 1e-4
# (a tenth of DTU's), from a DTU checkpoint:
#   python -m gcmvs.train +experiment=bld_finetune data.root=/path/to/BlendedMVS init_ckpt=/path/to/dtu.ckpt
# Differs from the reference finetune_bld.sh: N = 7 and M = 6 there (its M setting has no effect: the reference's GC code ignores it)
# and 16 epochs with lr halved after 8, 12, 16; each sample's own depth range (the reference takes batch
# element 0's interval for the whole batch: model.per_sample_range=false). Kept from it: weight decay 1e-3,
# ξp in [1, 2], batch 2 per device, validation with the training N. Metrics in depth intervals (EPE, e1, e3).
defaults:
  - override /data: blendedmvs
  - override /trainer: gpu

init_ckpt: ${required:init_ckpt,a DTU checkpoint to fine-tune from}
monitor: val/epe_intervals
data:
  num_views_net: 5
  num_depth: 128
  batch_size: 2
  num_workers: 8
gc:
  num_gc_views: 8
model:
  per_sample_range: true
trainer:
  max_epochs: 10
module:
  lr: 1.0e-4
  weight_decay: 1.0e-3
  lr_milestones: [8]
  lr_gamma: 0.5
