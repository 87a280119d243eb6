# Opt-in DTU point-cloud metrics on the synthetic DTU data (data=synthetic), CPU-sized:
#   python -m gcmvs.train +experiment=smoke +callbacks/pointcloud=synthetic
# scenes_root and gt_root null: the DataModule's scans are written in the DTU test layout, with their
# evaluation ground truth, into data.cache_dir with the same generator settings (the same scenes), once.
# Otherwise as dtu.yaml, with a smaller input and fewer planes.
_target_: gcmvs.lit.pointcloud.PointCloudMetrics
folder: ${paths.output_dir}/pointcloud
scenes_root: null
gt_root: null
scans: null                  # null = data.val_scans
every_n_epochs: 1
num_views: 5
num_depth: 192
interval_scale: 1.06
max_size: [128, 160]         # the 400x300 synthetic test images -> 160x96 network input
ndepths: [32, 16, 8]
depth_interval_ratios: [1.6, 0.7, 0.3]
method: normal
fusion: null
precision: 32
batch_size: 1
num_workers: 0
