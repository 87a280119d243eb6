# @package _global_
# The DTU ablations (paper Tables 3-6): dtu_m8 trained 16 epochs instead of 9, so that every row's run
# contains the paper's optimal epoch (Table 4 prints 12 and 13; Table 6's baselines train 16). lr 1e-3 halved
# after epochs 8 and 12 (the milestones of the reference train.sh within 16 epochs), so the first 9 epochs
# are exactly the paper's 9-epoch training. gcmvs.experiments.job scores every epoch's checkpoint and reports
# the best (the paper's "Opt. Epoch"); a +pipeline= (Table 6) sets its own network's schedule.
#   python -m gcmvs.experiments run table4 data.root=... protocol.scenes_root=... protocol.gt_root=...
defaults:
  - dtu_m8
  - _self_

trainer:
  max_epochs: 16
module:
  lr_milestones: [8, 12]
