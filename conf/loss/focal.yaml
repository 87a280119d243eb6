# Focal loss over the depth hypotheses (TransMVSNet's form), otherwise the GC-MVSNet settings of ce.yaml.
# TransMVSNet's paper: gamma 0 on DTU, 2 on BlendedMVS; its code uses 0, stage weights (1, 1, 1) and a per-image mean.
_target_: gcmvs.losses.CrossEntropyLoss
stage_weights: [1.0, 1.0, 2.0]
penalty: null
reduction: per_sample
gamma: 2.0
out_of_range: snap
