# GC-weighted cross-entropy over the depth hypotheses, as the reference implementation (paper setting).
# `penalty` is the GC penalty callable (stage, depth, batch) -> (xi, stats); null trains without GC weighting.
_target_: gcmvs.losses.CrossEntropyLoss
stage_weights: [1.0, 1.0, 2.0]  # train.sh "1.0,1.0,2.0"
penalty: null
reduction: per_sample  # mean over the batch of per-image means (reference); "pooled" = all valid pixels together
gamma: 0.0
out_of_range: snap  # GT outside the hypotheses supervises the edge plane (reference); "mask" drops it
