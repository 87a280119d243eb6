# GC-MVSNet network (paper / reference DTU training defaults). The GC penalty and the loss are configured elsewhere.
_target_: gcmvs.models.GCMVSNet
feature: deformable                     # deformable (GC-MVSNet) | arf (TransMVSNet's deformable heads) | plain
norm: gn_ws                             # gn_ws (GroupNorm + weight standardisation) | bn (BatchNorm)
ndepths: [48, 32, 8]                    # planes per stage (multiples of 8)
depth_interval_ratios: [2.0, 0.8, 0.4]  # r_s; stage 1 always spans the file range (r_1 has no effect)
per_sample_range: false                 # false = interval of batch element 0 for the whole batch (reference)
clamp_hypotheses: false                 # false = stage-2/3 planes may leave the depth range (as the original)
cr_base_channels: 8                     # base channels of the three 3-D U-Nets
ws_per_output: false                    # false = reference WS of transposed convs (per input channel)
