# After the fine-tune: depth maps of the Tanks and Temples scenes with the job's best.ckpt (gcmvs.test
# scenes=tnt), dynamic fusion, and the leaderboard submission (eval/submission/{scene}.ply, {scene}.log).
# The intermediate / advanced scenes have no public ground truth: their F-scores come from the leaderboard.
benchmark: tnt
ckpt_path: null
scenes: tnt
scenes_root: ${required:protocol.scenes_root,the Tanks and Temples test set with intermediate/SCENE and advanced/SCENE}
gt_root: null
depth_interval_ratios: null
test_overrides: []
fusion: {method: dynamic, dataset: tnt}
tau: null                      # F-score threshold, scene units (used only with a ground truth)
synthetic: null
