# Tiny synthetic variant of protocol=tnt: generated Tanks-and-Temples-layout scenes with the real scene
# names (16 generated, the preset's 14 used), 3 views each, 32 x 64 depth maps from 2 views, tiny cascade,
# lenient dynamic fusion; F-scores against points sampled on the generated surfaces at tau = 5 mm (scene
# units: metres). Tests the machinery only.
defaults:
  - tnt
  - _self_

scenes_root: null
test_overrides: ["scenes.num_views=2", "cascade.ndepths=[8,8,8]", "num_workers=0"]
fusion: {method: dynamic, dataset: tnt, thres_view: 1}
tau: 0.005
synthetic: {fmt: tnt, scenes: 16, views: 3, height: 32, width: 64, seed: 0}
