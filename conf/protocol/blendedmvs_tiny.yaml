# Tiny synthetic variant of protocol=blendedmvs: a generated BlendedMVS set of 2 scenes x 4 views (its
# validation scene is scored), depth maps at 64 x 96 from 2 views, tiny cascade. Tests the machinery only.
defaults:
  - blendedmvs
  - _self_

scenes_root: null
test_overrides: ["scenes.num_views=2", "scenes.max_size=[64,96]", "cascade.ndepths=[8,8,8]", "num_workers=0"]
synthetic: {fmt: blendedmvs, scenes: 2, views: 4, height: 128, width: 160, seed: 0}
