# What a `python -m gcmvs.experiments.job` job does after training: depth maps of the DTU test scans with the
# job's checkpoints/best.ckpt (gcmvs.test, the `scenes` preset), fusion, DTU scores -> eval.json.
benchmark: dtu
ckpt_path: null                # null: train, then use this job's best.ckpt; a path: test it, no training
scenes: dtu_test               # gcmvs.test preset (conf/scenes/)
scenes_root: ${required:evaluation.scenes_root,the DTU test set with scanN/images cams pair.txt}
gt_root: ${required:evaluation.gt_root,the DTU evaluation data with Points/stl and ObsMask}
depth_interval_ratios: null    # null: the preset's test-time ratios
test_overrides: []             # more gcmvs.test overrides, e.g. ["precision=bf16"]
fusion: {method: fusibile}     # gcmvs.fusion.fuse_scene method and thresholds; fusibile: the paper's DTU fusion (test_dtu.sh: prob 0.0, disparity 0.09, 2 views)
tau: null                      # tnt only
synthetic: null                # tiny variants: a generated test set (gcmvs.data.cache.ensure_synthetic)
