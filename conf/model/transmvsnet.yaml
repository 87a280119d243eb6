# TransMVSNet (Ding et al., CVPR 2022) on the gcmvs cascade: plain FPN with adaptive receptive field (deformable)
# heads, FMT, correlation cost volume with pixel-wise view weights, one 3-D U-Net per stage, winner-takes-all depth.
# Train with loss=focal (TransMVSNet) or loss=ce (TransMVSNet-B, the GC-MVSNet paper's baseline); GC with gc=default.
_target_: gcmvs.models.TransMVSNet
feature: arf                            # arf (TransMVSNet) | plain (no deformable conv) | deformable (GC-MVSNet)
norm: bn                                # bn (TransMVSNet) | gn_ws (GroupNorm + weight standardisation, GC-MVSNet)
ndepths: [48, 32, 8]                    # planes per stage (multiples of 8)
depth_interval_ratios: [4.0, 1.0, 0.5]  # TransMVSNet's train.sh; stage 1 always spans the file range (r_1 has no effect)
per_sample_range: false                 # false = interval of batch element 0 for the whole batch (as the original)
clamp_hypotheses: false                 # false = stage-2/3 planes may leave the depth range (as the original)
cr_base_channels: 8                     # base channels of the three 3-D U-Nets
