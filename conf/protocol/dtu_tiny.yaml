# Tiny synthetic variant of protocol=dtu: one generated DTU-test-layout scan (3 views) with its
# evaluation ground truth (in paths.cache_dir), 64 x 64 depth maps from 2 views, tiny cascade, lenient
# fusion. Tests the machinery only.
defaults:
  - dtu
  - _self_

scenes_root: null              # the generated set
gt_root: null
test_overrides: ["scenes.scenes=[scan1]", "scenes.num_views=2", "scenes.max_size=[64,96]",
                 "cascade.ndepths=[8,8,8]", "num_workers=0"]
fusion: {method: normal, thres_view: 1, conf: 0.0}
synthetic: {fmt: dtu_test, scenes: 1, views: 3, height: 128, width: 160, seed: 0}
