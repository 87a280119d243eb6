# Penalty range [1, 3] (paper Table 3; the reference's train.sh for DTU, avg_weight_gap "0.2").
defaults:
  - default
  - _self_

max_penalty: 3.0
