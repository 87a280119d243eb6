# @package _global_
# The synthetic scans in the DTU test layout, generated once into the cache with their evaluation ground truth
# (score the fused clouds with `python -m gcmvs.evaluate dtu --gt <the generated folder, printed in the log>`).
# Same generator settings as data=synthetic, so scan n is the same scene the training data shows; no data needed:
#   python -m gcmvs.test scenes=synthetic ckpt_path=CKPT
scenes:
  _target_: gcmvs.data.testsets.synthetic_test_set
  cache_dir: ${paths.cache_dir}
  num_scenes: 3              # scans generated (data.scenes of data=synthetic)
  scenes: null               # which of them, a list as in every preset (null: all)
  views: 16
  height: 128
  width: 160
  generator_seed: 0
  num_views: 5
  num_depth: 192
  interval_scale: 1.06
  max_size: [128, 160]       # the 400x300 test images -> 160x96 network input
  cam_dir: cams
  image_dirs: [images]
  depth_line: min_interval
  range_rule: dtu
  pair_file: pair.txt
