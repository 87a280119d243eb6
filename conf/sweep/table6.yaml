# @package _global_
# Paper Table 6 (WACV camera-ready: Table 7): the GC penalty and the other modifications (deformable FPN with
# GroupNorm + weight standardisation, paper §3.4) as plug-ins, in the paper's row order — each network as
# published, + Other, + GC (conf/pipeline/*, docs/models.md). Each pipeline file sets its network's training
# schedule: CasMVSNet's and TransMVSNet's 16 epochs from their public scripts; GC-MVSNet's rows that of the
# experiment (dtu_ablation, 16 epochs). Every epoch is scored; the best is the row's epoch.
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      +pipeline: casmvsnet,casmvsnet_other,casmvsnet_gc,transmvsnet,transmvsnet_other,transmvsnet_gc,transmvsnet_b,gcmvsnet_no_gc,transmvsnet_b_gc,gcmvsnet
