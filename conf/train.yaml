# Root config. Groups mirror src/gcmvs: model/ (networks), loss/ (per-pixel losses), gc/ (the GC penalty).
# The penalty is handed to the loss, so `gc=off` trains the same pipeline without geometric consistency.
# Experiments are `# @package _global_` overrides selected with `+experiment=NAME`.
defaults:
  - model: gcmvsnet
  - loss: ce
  - gc: default
  - _self_

loss:
  penalty: ${gc}
