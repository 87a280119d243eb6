# After training: depth maps of the BlendedMVS validation scenes with the job's best.ckpt (gcmvs.test
# scenes=blendedmvs), scored by `python -m gcmvs.evaluate blendedmvs` (EPE, e1, e3) -> eval.json.
benchmark: blendedmvs
ckpt_path: null
scenes: blendedmvs
scenes_root: ${required:protocol.scenes_root,the BlendedMVS root with validation_list.txt and the scenes}
gt_root: null                  # the ground truth is under scenes_root
depth_interval_ratios: null
test_overrides: []
fusion: null
tau: null
synthetic: null
