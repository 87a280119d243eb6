# Opt-in DTU point-cloud metrics (gcmvs.lit.pointcloud.PointCloudMetrics), added to the callbacks as
# callbacks.pointcloud by `+callbacks/pointcloud=dtu`: after every every_n_epochs-th epoch's validation the
# scans are inferred with the reference DTU test settings, fused ("normal", its defaults) and scored like
# `python -m gcmvs.evaluate dtu`; logged as val/pointcloud/{acc,comp,overall}_mm and
# val/pointcloud/scan{n}/overall_mm. Real DTU, e.g.
#   python -m gcmvs.train +experiment=dtu_m8 data.root=... +callbacks/pointcloud=dtu \
#     callbacks.pointcloud.scenes_root=/data/dtu_val_test_layout callbacks.pointcloud.gt_root="/data/SampleSet/MVS Data"
# Cost per evaluation: one test-time inference of every view of every scan, its fusion and the 0.2 mm scorer.
_target_: gcmvs.lit.pointcloud.PointCloudMetrics
folder: ${paths.output_dir}/pointcloud   # the last evaluation's mvsnet{scan:03d}_l3.ply and scores.json
# REQUIRED (null gives an error that says what to set): the scans in the MVSNet DTU test layout
# (scanN/images/ or images_post/, scanN/cams/, scanN/pair.txt) ...
scenes_root: null
# ... and the DTU evaluation ground truth (SampleSet/MVS Data with Points/stl/ and ObsMask/).
gt_root: null
scans: null                  # null = data.val_scans
every_n_epochs: 1
num_views: 5                 # the reference DTU test settings (conf/scenes/dtu_test.yaml)
num_depth: 192
interval_scale: 1.06
max_size: [864, 1152]
ndepths: [48, 32, 8]
depth_interval_ratios: [1.6, 0.7, 0.3]
method: normal               # normal | dynamic | fusibile (the paper's DTU fusion; all views against all)
fusion: null                 # the method's thresholds, e.g. callbacks.pointcloud.fusion={conf:0.1,thres_view:3}; null = its defaults
precision: 32                # 32 | bf16 | 16 (autocast)
batch_size: 1
num_workers: 2
