# Root config of `python -m gcmvs.train`. Groups mirror src/gcmvs: data/ (DataModules), model/ (networks),
# loss/ (per-pixel losses), gc/ (the GC penalty), module/ (the LightningModule: optimiser, schedule, metrics),
# trainer/, callbacks/, logger/, paths/, hydra/. Experiments are `# @package _global_` files selected with
# `+experiment=NAME` (deliberately no `experiment: null` default, so `+experiment=` works); ablation grids
# are `+sweep=NAME` (Hydra multirun). Opt-in callbacks are groups below callbacks/ that add one entry:
# `+callbacks/pointcloud=synthetic` (data=synthetic) or `=dtu` (needs callbacks.pointcloud.scenes_root and
# .gt_root) adds callbacks.pointcloud, the DTU point-cloud metrics val/pointcloud/* (gcmvs.lit.pointcloud).
# Every key is checked: an unknown one is an error.
defaults:
  - data: synthetic
  - model: gcmvsnet
  - loss: ce
  - gc: default
  - module: default
  - callbacks: default
  - logger: csv
  - trainer: cpu
  - paths: default
  - hydra: default
  - _self_

# The GC penalty is handed to the loss, so `gc=off` trains the same pipeline without geometric consistency.
loss:
  penalty: ${gc}

task_name: train
tags: [dev]
seed: 0                  # model init and data order (0 is honoured); null = not seeded
train: true              # false: only validate (the initial weights, init_ckpt or ckpt_path)
ckpt_path: null          # null: resume this run folder's newest checkpoint if any; last: the newest unfinished
                         # run of the same command; or a Lightning checkpoint path
init_ckpt: null          # network weights only (gcmvs, converted or reference checkpoint), e.g. for fine-tunes
monitor: val/abs_err_mm  # best checkpoint and metrics.json "best" (BlendedMVS: val/epe_intervals)
monitor_mode: min
