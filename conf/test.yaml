# Root config of `python -m gcmvs.test`: depth maps of test scenes from a checkpoint. Scene presets are
# `scenes=dtu_test|tnt|custom|blendedmvs` (each sets the reference's test settings) or
# `scenes=synthetic` (generated scans, no data needed); every key is checked.
defaults:
  - _self_
  - scenes: dtu_test
  - paths: default
  - hydra: default

task_name: test
ckpt_path: ???          # a gcmvs.train checkpoint, a converted one, or the reference's released checkpoint
out_dir: ${paths.output_dir}   # rerun with the same out_dir to continue; views already written are skipped
overwrite: false        # true: infer and write every view again
cascade:                # test-time cascade settings (they do not change the weights)
  ndepths: [48, 32, 8]
  depth_interval_ratios: [1.6, 0.7, 0.3]   # the reference's DTU test script
device: auto            # auto (cuda if available) | cpu | cuda | cuda:1 ...
precision: 32           # 32 | bf16 | 16 (autocast)
batch_size: 1           # reference views per forward pass
num_workers: 2
feature_cache_mb: 1024  # images' feature pyramids kept for the later views they serve (56 MB each at 864x1152)

# `--help` lists this command's own groups (not the training groups that share conf/)
hydra:
  help:
    app_name: gcmvs.test
    header: "python -m gcmvs.test scenes=NAME ckpt_path=CKPT [overrides]: depth maps of test scenes (what fusion reads)"
    footer: "--cfg job prints the composed config; --hydra-help lists Hydra's own options."
    template: |-
      ${hydra.help.header}

      == Configuration groups ==
      Compose your configuration from those groups (group=option)

      scenes: ${gcmvs_group_options:scenes}
      paths: ${gcmvs_group_options:paths}

      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
