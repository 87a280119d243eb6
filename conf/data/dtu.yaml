# DTU training / validation on the MVSNet-preprocessed training set, with the reference's scan splits.
# Every key is an argument of gcmvs.data.datamodules.DTUDataModule.
_target_: gcmvs.data.datamodules.DTUDataModule
# REQUIRED: the dtu_training folder (Cameras/pair.txt, Cameras/train/, Rectified/, Depths_raw/). null gives
# an error that says what to set (a `???` would stop earlier, in Hydra, with a bare "missing value").
root: null
# Reference split lists (lists/dtu/{train,val,test}.txt): 79 / 18 / 22 scans.
train_scans: [2, 6, 7, 8, 14, 16, 18, 19, 20, 22, 30, 31, 36, 39, 41, 42, 44, 45, 46, 47, 50, 51, 52, 53,
              55, 57, 58, 60, 61, 63, 64, 65, 68, 69, 70, 71, 72, 74, 76, 83, 84, 85, 87, 88, 89, 90, 91, 92,
              93, 94, 95, 96, 97, 98, 99, 100, 101, 102, 103, 104, 105, 107, 108, 109, 111, 112, 113, 115,
              116, 119, 120, 121, 122, 123, 124, 125, 126, 127, 128]
val_scans: [3, 5, 17, 21, 28, 35, 37, 38, 40, 43, 56, 59, 66, 67, 82, 86, 106, 117]
num_views_net: 5                    # N: views the network sees in training (reference + N-1 sources)
num_gc_views: ${gc.num_gc_views}    # M: source views whose GT the GC penalty uses (one value with gc)
val_views: all                      # all: validate with all 1 + max(N-1, M) views (reference); net: with N
lights: [0, 1, 2, 3, 4, 5, 6]       # training lights, one sample each
val_lights: [0, 1, 2, 3, 4, 5, 6]   # validation lights
interval_scale: 1.06                # multiplies the cameras' depth interval (2.5 mm -> 2.65 mm)
num_depth: 192                      # D: hypotheses of the depth range
train_crop: null                    # [h, w]: train on random h x w windows of every view (null: whole images)
batch_size: 1                       # PER DEVICE: effective batch = batch_size x devices x nodes
val_batch_size: null                # per device; null = batch_size
num_workers: 4                      # loader worker processes per device
pin_memory: null                    # null = pin when CUDA is available
persistent_workers: true            # keep workers between epochs (ignored with num_workers 0)
seed: 0                             # data-order seed (epoch e's permutation depends on seed and e only)
