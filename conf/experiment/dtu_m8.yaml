# @package _global_
# The paper's DTU training (GC-MVSNet, WACV 2024, §4.1): N = 5 network views, M = 8 GC source views, 512x640
# images, 48/32/8 planes, depth-interval ratios 2.0/0.8/0.4, D_pixel 1/0.5/0.25 px, D_depth 0.01/0.005/0.0025,
# ξp in [1, 2] (Table 3's best), stage weights 1/1/2, batch 3, 9 epochs, lr 1e-3 halved after epoch 8.
# Network, loss and GC settings are the defaults of model=gcmvsnet loss=ce gc=default, so a +sweep= or
# +pipeline= can still replace them.
#   python -m gcmvs.train +experiment=dtu_m8 data.root=/path/to/dtu_training
# This is also the setting of the reference's released checkpoint (its folder def_8S_InConsAvg12_b3_DI284_G7:
# M = 8, ξp in [1, 2], batch 3, DIR 2.0/0.8/0.4). The DTU ablations train it 16 epochs: +experiment=dtu_ablation.
# Differs from the reference train.sh (reproduced by +experiment=dtu_reference_script): N = 3 there, ξp in
# [1, 3], batch 1, 36 epochs with lr halved after 8, 12, 16, 20. As in the reference: validation feeds the
# network all M + 1 views (data.val_views=net for N), all 7 lights, weight decay 1e-4, no augmentation.
# Batch 3 is per device (the paper trained on 8 GPUs: with trainer=ddp the effective batch is 3 x devices).
defaults:
  - override /data: dtu
  - override /trainer: gpu

data:
  num_views_net: 5
  batch_size: 3
  num_workers: 8
trainer:
  max_epochs: 9
callbacks:
  steps:
    every_n_train_steps: 1000
module:
  lr: 1.0e-3
  weight_decay: 1.0e-4
  lr_milestones: [8]
  lr_gamma: 0.5
