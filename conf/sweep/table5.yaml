# @package _global_
# Paper Table 5 (WACV camera-ready: Table 6): the seven (D_pixel, D_depth) rows, per stage coarse/intermediate/
# refine, as PAIRS (one job per row, not a cross product); M = 8, 16 epochs (experiment dtu_ablation). Row 5 is
# the paper's setting.
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      gc: >-
        {pixel_thresh:[4,3,2],depth_thresh:[0.04,0.03,0.02]},
        {pixel_thresh:[3,2.25,1.5],depth_thresh:[0.03,0.0225,0.015]},
        {pixel_thresh:[2,1.5,1.0],depth_thresh:[0.02,0.015,0.01]},
        {pixel_thresh:[1,0.8,0.6],depth_thresh:[0.01,0.008,0.006]},
        {pixel_thresh:[1,0.5,0.25],depth_thresh:[0.01,0.005,0.0025]},
        {pixel_thresh:[0.8,0.3,0.2],depth_thresh:[0.008,0.003,0.002]},
        {pixel_thresh:[0.5,0.2,0.1],depth_thresh:[0.005,0.002,0.001]}
