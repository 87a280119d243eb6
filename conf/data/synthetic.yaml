# Synthetic DTU (default data): small scans rendered once into the cache, then loaded exactly like DTU
# (same DataModule, same files). Every key is an argument of gcmvs.data.datamodules.SyntheticDTUDataModule.
_target_: gcmvs.data.datamodules.SyntheticDTUDataModule
cache_dir: ${paths.cache_dir}       # generated into cache_dir/<name from the settings and generator version>
scenes: 3                           # scans 1..3
views: 16                           # views per scan (>= 1 + max(N-1, M))
height: 128                         # image size 512s x 640s (s = 1/4); raw GT 1200s x 1600s
width: 160
generator_seed: 0                   # fixes every generated file
train_scans: null                   # null = all scans but the last
val_scans: null                     # null = the last scan
num_views_net: 5                    # N
num_gc_views: ${gc.num_gc_views}    # M (one value with the penalty)
val_views: all                      # all: 1 + max(N-1, M) views in validation (reference); net: N
lights: [0, 1, 2, 3, 4, 5, 6]
val_lights: [3]                     # one light keeps validation short
interval_scale: 1.06
num_depth: 192
train_crop: null                    # [h, w]: train on random h x w windows of every view (null: whole images)
batch_size: 1                       # PER DEVICE
val_batch_size: null
num_workers: 0                      # CPU-friendly default: load in the main process
pin_memory: null
persistent_workers: false
seed: 0
