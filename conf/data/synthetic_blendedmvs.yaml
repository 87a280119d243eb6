# Synthetic BlendedMVS: small scenes rendered once into the cache, then loaded exactly like BlendedMVS.
# Every key is an argument of gcmvs.data.datamodules.SyntheticBlendedMVSDataModule.
_target_: gcmvs.data.datamodules.SyntheticBlendedMVSDataModule
cache_dir: ${paths.cache_dir}       # generated into cache_dir/<name from the settings and generator version>
scenes: 3                           # >= 2: the generator lists about 1/8 of them (at least 1) for validation
views: 16
height: 128
width: 160
generator_seed: 0
style: default                      # default | easy: 1-2 convex objects, high-contrast texture, a 60° camera arc
train_list: training_list.txt       # written by the generator
val_list: validation_list.txt
num_views_net: 7
num_gc_views: ${gc.num_gc_views}
val_views: net
num_depth: 128
batch_size: 1                       # PER DEVICE
val_batch_size: null
num_workers: 0
pin_memory: null
persistent_workers: false
seed: 0
