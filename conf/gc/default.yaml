# Geometric-consistency penalty, paper settings (GC-MVSNet, WACV 2024): M = 8 source views, per-stage
# thresholds for stages 1-3 (pixels at that stage's resolution; relative depth), penalty range [1, 2].
_target_: gcmvs.consistency.GCPenalty
num_gc_views: 8
pixel_thresh: [1.0, 0.5, 0.25]
depth_thresh: [0.01, 0.005, 0.0025]
max_penalty: 2.0
# Views where a pixel leaves the source image or lands on invalid GT count as inconsistent (the reference).
count_invalid: true
enabled: true
