# CasMVSNet (Gu et al., CVPR 2020) on the gcmvs cascade: plain FPN, variance cost volume, one 3-D U-Net per
# stage, soft-argmin depth regression. Train with loss=smooth_l1; add the GC penalty with gc=default.
_target_: gcmvs.models.CasMVSNet
feature: plain                          # plain (CasMVSNet) | arf (TransMVSNet's deformable heads) | deformable (GC-MVSNet)
norm: bn                                # bn (CasMVSNet) | gn_ws (GroupNorm + weight standardisation, GC-MVSNet)
ndepths: [48, 32, 8]                    # planes per stage (multiples of 8)
depth_interval_ratios: [4.0, 2.0, 1.0]  # CasMVSNet's defaults; stage 1 always spans the file range (r_1 has no effect)
per_sample_range: false                 # false = interval of batch element 0 for the whole batch (as the original)
clamp_hypotheses: false                 # false = stage-2/3 planes may leave the depth range (as the original)
cr_base_channels: 8                     # base channels of the three 3-D U-Nets
