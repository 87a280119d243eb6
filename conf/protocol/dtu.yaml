# What a `python -m gcmvs.experiments.job` job does after training: depth maps of the DTU test scans (gcmvs.test,
# the `scenes` preset: 864x1152, N = 5, DIR 1.6/0.7/0.3) of every epoch's checkpoint, fusion, DTU scores; the
# best epoch -> eval.json (the paper's optimal epoch). With ckpt_path: that one checkpoint, no training.
benchmark: dtu
ckpt_path: null                # null: train, then score every epoch's checkpoint; a path: test it, no training
scenes: dtu_test               # gcmvs.test preset (conf/scenes/)
scenes_root: ${required:protocol.scenes_root,the DTU test set with scanN/images cams pair.txt}
gt_root: ${required:protocol.gt_root,the DTU evaluation data with Points/stl and ObsMask}
depth_interval_ratios: null    # null: the preset's test-time ratios
test_overrides: []             # more gcmvs.test overrides, e.g. ["precision=bf16"]
fusion: {method: fusibile}     # gcmvs.fusion.fuse_scene method and thresholds; fusibile: the paper's DTU fusion (test_dtu.sh: prob 0.0, disparity 0.09, 2 views)
epoch_selection: test          # which scans choose the epoch: test (what the paper did: every epoch scored on
                               # the test scans, the best reported) | val (every epoch scored on val_scenes,
                               # only the chosen one on the test scans: a clean protocol)
val_scenes: [scan3, scan5, scan17, scan21, scan28, scan35, scan37, scan38, scan40, scan43, scan56, scan59,
             scan66, scan67, scan82, scan86, scan106, scan117]   # MVSNet's DTU validation split
val_scenes_root: ${protocol.scenes_root}   # val_scenes in the test layout (scanN/images cams pair.txt)
tau: null                      # tnt only
synthetic: null                # tiny variants: a generated test set (gcmvs.data.cache.ensure_synthetic)
