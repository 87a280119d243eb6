# Smooth-L1 depth regression on outputs[stage]["depth"] (needs a differentiable, soft-argmin depth), as CasMVSNet.
_target_: gcmvs.losses.DepthRegressionLoss
stage_weights: [0.5, 1.0, 2.0]  # CasMVSNet train.py default --dlossw "0.5,1.0,2.0"
penalty: null
reduction: pooled  # CasMVSNet: mean over all valid pixels of the batch; "per_sample" = the GC-MVSNet reduction
beta: 1.0  # scene units; 0 gives L1
