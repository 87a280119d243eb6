# The paper's tables (GC-MVSNet, Vats et al., WACV 2024), typed in from its LaTeX source (supplement
# included), and how each of our rows is reproduced. Read by `python -m gcmvs.experiments run|collect TABLE`
# (src/gcmvs/experiments/tables.py checks it); tests/test_experiments.py compares every number here with the
# LaTeX tables of the paper.
#
# Per table:
#   title, numbering      what the table is; the arXiv numbering (the WACV camera-ready numbers differ)
#   benchmark             dtu | blendedmvs | tnt: what each job evaluates after training
#   experiment            `+experiment=` of the real run (conf/experiment/); null: no training (test-time sweep)
#   checkpoint            test-time tables only: the training of the checkpoint they test (`gcmvs.train`
#                         overrides; the tiny variant trains its model with them)
#   sweep                 `+sweep=` (conf/sweep/): one Hydra multirun job per job row, in the same order; null: 1 job
#   protocol              `+protocol=` of the real run (conf/protocol/: test set, fusion, scoring, epoch choice)
#   tiny                  the CPU-sized synthetic variant: `+size=` (training), `+protocol=` and more
#                         job overrides (`overrides`, e.g. 2 epochs so that the epoch selection is exercised)
#   metrics               name -> label, unit, better (lower | higher); the names are the keys of each job's
#                         eval.json "metrics"
#   rows                  in the paper's order: name, paper (value per metric; null = not printed), note, and
#                         either override (a job: the command-line override(s) that make it, as Hydra writes them
#                         into the job's .hydra/overrides.yaml) or `paper_only: true` (a peer's row, printed as
#                         the paper's; no job)
#   notes                 printed under the table
# "epoch" (Tables 4 and 6) is the paper's optimal epoch: every DTU training job scores each epoch's checkpoint
# through the point-cloud pipeline and reports the best one (1-based), chosen on the scans that
# protocol.epoch_selection names (conf/protocol/dtu.yaml).
version: 1
tables:
  table1:
    title: DTU test set, point clouds
    numbering: arXiv Table 1 (WACV Table 1)
    benchmark: dtu
    experiment: dtu_m8
    sweep: null
    protocol: dtu
    tiny: {size: tiny, protocol: dtu_tiny, overrides: &tiny_epochs ["trainer.max_epochs=2"]}
    metrics: &dtu_metrics
      acc: {label: accuracy, unit: mm, better: lower}
      comp: {label: completeness, unit: mm, better: lower}
      overall: {label: overall, unit: mm, better: lower}
    rows:
      - {name: Furu (traditional), paper_only: true, paper: {acc: 0.613, comp: 0.941, overall: 0.777}}
      - {name: Tola (traditional), paper_only: true, paper: {acc: 0.342, comp: 1.190, overall: 0.766}}
      - {name: Gipuma (traditional), paper_only: true, paper: {acc: 0.283, comp: 0.873, overall: 0.578}}
      - {name: COLMAP (traditional), paper_only: true, paper: {acc: 0.400, comp: 0.664, overall: 0.532}}
      - {name: SurfaceNet, paper_only: true, paper: {acc: 0.450, comp: 1.040, overall: 0.745}}
      - {name: MVSNet, paper_only: true, paper: {acc: 0.396, comp: 0.527, overall: 0.462}}
      - {name: P-MVSNet, paper_only: true, paper: {acc: 0.406, comp: 0.434, overall: 0.420}}
      - {name: R-MVSNet, paper_only: true, paper: {acc: 0.383, comp: 0.452, overall: 0.417}}
      - {name: Point-MVSNet, paper_only: true, paper: {acc: 0.342, comp: 0.411, overall: 0.376}}
      - {name: CasMVSNet, paper_only: true, paper: {acc: 0.325, comp: 0.385, overall: 0.355}}
      - {name: CVP-MVSNet, paper_only: true, paper: {acc: 0.296, comp: 0.406, overall: 0.351}}
      - {name: UCS-Net, paper_only: true, paper: {acc: 0.338, comp: 0.349, overall: 0.344}}
      - {name: AA-RMVSNet, paper_only: true, paper: {acc: 0.376, comp: 0.339, overall: 0.357}}
      - {name: UniMVSNet, paper_only: true, paper: {acc: 0.352, comp: 0.278, overall: 0.315}}
      - {name: TransMVSNet, paper_only: true, paper: {acc: 0.321, comp: 0.289, overall: 0.305}}
      - {name: "GBi-Net (re-tested, one fusion threshold for all scans)", paper_only: true,
         paper: {acc: 0.312, comp: 0.293, overall: 0.303}}
      - {name: MVSTER, paper_only: true, paper: {acc: 0.350, comp: 0.276, overall: 0.313}}
      - name: GC-MVSNet
        override: []
        paper: {acc: 0.330, comp: 0.260, overall: 0.295}
      - {name: "GBi-Net (scan-specific fusion thresholds)", paper_only: true,
         paper: {acc: 0.315, comp: 0.262, overall: 0.289}}
      - name: "GC-MVSNet (scan-specific fusion thresholds)"
        paper_only: true
        paper: {acc: 0.323, comp: 0.255, overall: 0.289}
        note: its per-scan fusion settings are not published, so it has no job
    notes:
      - "Test settings (paper §4.2, the scenes preset dtu_test): 864 x 1152 input, N = 5, DIR 1.6/0.7/0.3; fusion
        and its settings from conf/protocol/dtu.yaml (named in each job's eval.json)."
      - "To score a given checkpoint (e.g. the reference's released one) without training:
        `python -m gcmvs.experiments run table1 protocol.ckpt_path=CKPT protocol.scenes_root=DTU_TEST
        protocol.gt_root=DTU_EVAL`. The released checkpoint is the dtu_m8 setting (M = 8, ξp in [1, 2],
        batch 3, DIR 2.0/0.8/0.4: its folder name def_8S_InConsAvg12_b3_DI284_G7)."

  table2:
    title: BlendedMVS validation set, depth maps
    numbering: arXiv Table 2 (WACV Table 2)
    benchmark: blendedmvs
    experiment: bld_finetune
    sweep: null
    protocol: blendedmvs
    tiny: {size: tiny_blendedmvs, protocol: blendedmvs_tiny}
    metrics:
      epe: {label: EPE, unit: depth intervals, better: lower}
      e1: {label: e1, unit: "%", better: lower}
      e3: {label: e3, unit: "%", better: lower}
    rows:
      - {name: MVSNet, paper_only: true, paper: {epe: 1.49, e1: 21.98, e3: 8.32}}
      - {name: CasMVSNet, paper_only: true, paper: {epe: 1.43, e1: 19.01, e3: 9.77}}
      - {name: CVP-MVSNet, paper_only: true, paper: {epe: 1.90, e1: 19.73, e3: 10.24}}
      - {name: Vis-MVSNet, paper_only: true, paper: {epe: 1.47, e1: 15.14, e3: 5.13}}
      - {name: EPP-MVSNet, paper_only: true, paper: {epe: 1.17, e1: 12.66, e3: 6.20}}
      - {name: TransMVSNet, paper_only: true, paper: {epe: 0.73, e1: 8.32, e3: 3.62}}
      - name: GC-MVSNet
        override: []
        paper: {epe: 0.48, e1: 7.48, e3: 2.78}
    notes:
      - "The paper follows Darmon et al. (its text: e1 / e3 = pixels with an error above 1 mm / 3 mm); ours, as
        Darmon: EPE, and e1 / e3 = percentage of pixels with an error above 1 / 3 depth intervals, the interval
        being (max - min) / 128 of the camera file (experiments/README.md)."

  tnt:
    title: Tanks and Temples, F-score per scene
    numbering: arXiv Table (Tanks and Temples; WACV Table 3)
    benchmark: tnt
    experiment: tnt_finetune
    sweep: null
    protocol: tnt
    tiny: {size: tiny_blendedmvs, protocol: tnt_tiny}
    metrics:
      intermediate_mean: {label: intermediate mean, unit: "%", better: higher}
      Family: {label: Family, unit: "%", better: higher}
      Francis: {label: Francis, unit: "%", better: higher}
      Horse: {label: Horse, unit: "%", better: higher}
      Lighthouse: {label: Lighthouse, unit: "%", better: higher}
      M60: {label: M60, unit: "%", better: higher}
      Panther: {label: Panther, unit: "%", better: higher}
      Playground: {label: Playground, unit: "%", better: higher}
      Train: {label: Train, unit: "%", better: higher}
      advanced_mean: {label: advanced mean, unit: "%", better: higher}
      Auditorium: {label: Auditorium, unit: "%", better: higher}
      Ballroom: {label: Ballroom, unit: "%", better: higher}
      Courtroom: {label: Courtroom, unit: "%", better: higher}
      Museum: {label: Museum, unit: "%", better: higher}
      Palace: {label: Palace, unit: "%", better: higher}
      Temple: {label: Temple, unit: "%", better: higher}
    rows:
      - name: COLMAP
        paper_only: true
        paper: {intermediate_mean: 42.14, Family: 50.41, Francis: 22.25, Horse: 26.63, Lighthouse: 56.53,
                M60: 44.83, Panther: 46.97, Playground: 48.53, Train: 42.04, advanced_mean: 27.24,
                Auditorium: 16.02, Ballroom: 25.23, Courtroom: 34.70, Museum: 41.51, Palace: 18.05,
                Temple: 27.94}
      - name: P-MVSNet
        paper_only: true
        paper: {intermediate_mean: 55.62, Family: 70.04, Francis: 44.64, Horse: 40.22, Lighthouse: 65.20,
                M60: 55.08, Panther: 55.17, Playground: 60.37, Train: 54.29, advanced_mean: null,
                Auditorium: null, Ballroom: null, Courtroom: null, Museum: null, Palace: null, Temple: null}
      - name: R-MVSNet
        paper_only: true
        paper: {intermediate_mean: 50.55, Family: 73.01, Francis: 54.56, Horse: 43.42, Lighthouse: 43.88,
                M60: 46.80, Panther: 46.69, Playground: 50.87, Train: 45.25, advanced_mean: 29.55,
                Auditorium: 19.49, Ballroom: 31.45, Courtroom: 29.99, Museum: 42.31, Palace: 22.94,
                Temple: 31.10}
      - name: Point-MVSNet
        paper_only: true
        paper: {intermediate_mean: 48.27, Family: 61.79, Francis: 41.15, Horse: 34.20, Lighthouse: 50.79,
                M60: 51.97, Panther: 50.85, Playground: 52.38, Train: 43.06, advanced_mean: null,
                Auditorium: null, Ballroom: null, Courtroom: null, Museum: null, Palace: null, Temple: null}
      - name: CasMVSNet
        paper_only: true
        paper: {intermediate_mean: 56.84, Family: 76.37, Francis: 58.45, Horse: 46.26, Lighthouse: 55.81,
                M60: 56.11, Panther: 54.06, Playground: 58.18, Train: 49.51, advanced_mean: 31.12,
                Auditorium: 19.81, Ballroom: 38.46, Courtroom: 29.10, Museum: 43.87, Palace: 27.36,
                Temple: 28.11}
      - name: CVP-MVSNet
        paper_only: true
        paper: {intermediate_mean: 54.03, Family: 76.50, Francis: 47.74, Horse: 36.34, Lighthouse: 55.12,
                M60: 57.28, Panther: 54.28, Playground: 57.43, Train: 47.54, advanced_mean: null,
                Auditorium: null, Ballroom: null, Courtroom: null, Museum: null, Palace: null, Temple: null}
      - name: UCS-Net
        paper_only: true
        paper: {intermediate_mean: 54.83, Family: 76.09, Francis: 53.16, Horse: 43.03, Lighthouse: 54.00,
                M60: 55.60, Panther: 51.49, Playground: 57.38, Train: 47.89, advanced_mean: null,
                Auditorium: null, Ballroom: null, Courtroom: null, Museum: null, Palace: null, Temple: null}
      - name: AA-RMVSNet
        paper_only: true
        paper: {intermediate_mean: 61.51, Family: 77.77, Francis: 59.53, Horse: 51.53, Lighthouse: 64.02,
                M60: 64.05, Panther: 59.47, Playground: 60.85, Train: 54.90, advanced_mean: 33.53,
                Auditorium: 20.96, Ballroom: 40.15, Courtroom: 32.05, Museum: 46.01, Palace: 29.28,
                Temple: 32.71}
      - name: UniMVSNet
        paper_only: true
        paper: {intermediate_mean: 64.36, Family: 81.20, Francis: 66.43, Horse: 53.11, Lighthouse: 63.46,
                M60: 66.09, Panther: 64.84, Playground: 62.23, Train: 57.53, advanced_mean: 38.96,
                Auditorium: 28.33, Ballroom: 44.36, Courtroom: 39.74, Museum: 52.89, Palace: 33.80,
                Temple: 34.63}
      - name: TransMVSNet
        paper_only: true
        paper: {intermediate_mean: 63.52, Family: 80.92, Francis: 65.83, Horse: 56.94, Lighthouse: 62.54,
                M60: 63.06, Panther: 60.00, Playground: 60.20, Train: 58.67, advanced_mean: 37.00,
                Auditorium: 24.84, Ballroom: 44.59, Courtroom: 34.77, Museum: 46.49, Palace: 34.69,
                Temple: 36.62}
      - name: GBi-Net
        paper_only: true
        paper: {intermediate_mean: 61.42, Family: 79.77, Francis: 67.69, Horse: 51.81, Lighthouse: 61.25,
                M60: 60.37, Panther: 55.87, Playground: 60.67, Train: 53.89, advanced_mean: 37.32,
                Auditorium: 29.77, Ballroom: 42.12, Courtroom: 36.30, Museum: 47.69, Palace: 31.11,
                Temple: 36.39}
      - name: MVSTER
        paper_only: true
        paper: {intermediate_mean: 60.92, Family: 80.21, Francis: 63.51, Horse: 52.30, Lighthouse: 61.38,
                M60: 61.47, Panther: 58.16, Playground: 58.98, Train: 51.38, advanced_mean: 37.53,
                Auditorium: 26.68, Ballroom: 42.14, Courtroom: 35.65, Museum: 49.37, Palace: 32.16,
                Temple: 39.19}
      - name: GC-MVSNet
        override: []
        paper: {intermediate_mean: 62.74, Family: 80.87, Francis: 67.13, Horse: 53.82, Lighthouse: 61.05,
                M60: 62.60, Panther: 59.64, Playground: 58.68, Train: 58.48, advanced_mean: 38.74,
                Auditorium: 25.37, Ballroom: 46.50, Courtroom: 36.65, Museum: 49.97, Palace: 35.81,
                Temple: 38.11}
    notes:
      - "The intermediate and advanced scenes have no public ground truth: the job writes the leaderboard
        submission (eval/submission/{scene}.ply and {scene}.log) and leaves the F-scores empty; add them to
        the job's eval.json metrics once the leaderboard has scored the submission."
      - "GC-MVSNet's eight intermediate scores as printed average 62.78, its printed mean is 62.74 (the
        leaderboard's mean may have been copied from another submission); the six advanced scores average
        38.735 (printed 38.74)."

  table3:
    title: Range of the GC penalty ξp (DTU)
    numbering: arXiv Table 3 (WACV Table 4)
    benchmark: dtu
    experiment: dtu_ablation
    sweep: table3
    protocol: dtu
    tiny: {size: tiny, protocol: dtu_tiny, overrides: *tiny_epochs}
    metrics: *dtu_metrics
    rows:
      - {name: "ξp in [1, 3]", override: [gc.max_penalty=3], paper: {acc: 0.331, comp: 0.270, overall: 0.3005}}
      - {name: "ξp in [1, 2]", override: [gc.max_penalty=2], paper: {acc: 0.330, comp: 0.260, overall: 0.295}}

  table4:
    title: Number of GC source views M (DTU)
    numbering: arXiv Table 4 (WACV Table 5)
    benchmark: dtu
    experiment: dtu_ablation
    sweep: table4
    protocol: dtu
    tiny: {size: tiny, protocol: dtu_tiny, overrides: *tiny_epochs}
    metrics: &dtu_epoch_metrics
      acc: {label: accuracy, unit: mm, better: lower}
      comp: {label: completeness, unit: mm, better: lower}
      overall: {label: overall, unit: mm, better: lower}
      epoch: {label: optimal epoch, unit: epochs, better: lower}
    rows:
      - {name: M = 4, override: [gc.num_gc_views=4], paper: {acc: 0.343, comp: 0.264, overall: 0.3035, epoch: 12}}
      - {name: M = 5, override: [gc.num_gc_views=5], paper: {acc: 0.342, comp: 0.271, overall: 0.3065, epoch: 13}}
      - {name: M = 6, override: [gc.num_gc_views=6], paper: {acc: 0.326, comp: 0.271, overall: 0.298, epoch: 9}}
      - {name: M = 7, override: [gc.num_gc_views=7], paper: {acc: 0.332, comp: 0.270, overall: 0.301, epoch: 10}}
      - {name: M = 8, override: [gc.num_gc_views=8], paper: {acc: 0.330, comp: 0.260, overall: 0.295, epoch: 9}}
      - {name: M = 9, override: [gc.num_gc_views=9], paper: {acc: 0.328, comp: 0.280, overall: 0.304, epoch: 9}}
      - {name: M = 10, override: [gc.num_gc_views=10], paper: {acc: 0.329, comp: 0.268, overall: 0.298, epoch: 10}}

  table5:
    title: GC thresholds D_pixel / D_depth per stage (DTU)
    numbering: arXiv Table 5 (WACV Table 6)
    benchmark: dtu
    experiment: dtu_ablation
    sweep: table5
    protocol: dtu
    tiny: {size: tiny, protocol: dtu_tiny, overrides: *tiny_epochs}
    metrics: *dtu_metrics
    rows:
      - name: "D_pixel 4/3/2, D_depth 0.04/0.03/0.02"
        override: ["gc={pixel_thresh:[4,3,2],depth_thresh:[0.04,0.03,0.02]}"]
        paper: {acc: null, comp: null, overall: 0.302}
      - name: "D_pixel 3/2.25/1.5, D_depth 0.03/0.0225/0.015"
        override: ["gc={pixel_thresh:[3,2.25,1.5],depth_thresh:[0.03,0.0225,0.015]}"]
        paper: {acc: null, comp: null, overall: 0.302}
      - name: "D_pixel 2/1.5/1, D_depth 0.02/0.015/0.01"
        override: ["gc={pixel_thresh:[2,1.5,1.0],depth_thresh:[0.02,0.015,0.01]}"]
        paper: {acc: null, comp: null, overall: 0.298}
      - name: "D_pixel 1/0.8/0.6, D_depth 0.01/0.008/0.006"
        override: ["gc={pixel_thresh:[1,0.8,0.6],depth_thresh:[0.01,0.008,0.006]}"]
        paper: {acc: null, comp: null, overall: 0.303}
      - name: "D_pixel 1/0.5/0.25, D_depth 0.01/0.005/0.0025 (the paper's setting)"
        override: ["gc={pixel_thresh:[1,0.5,0.25],depth_thresh:[0.01,0.005,0.0025]}"]
        paper: {acc: null, comp: null, overall: 0.295}
      - name: "D_pixel 0.8/0.3/0.2, D_depth 0.008/0.003/0.002"
        override: ["gc={pixel_thresh:[0.8,0.3,0.2],depth_thresh:[0.008,0.003,0.002]}"]
        paper: {acc: null, comp: null, overall: 0.303}
      - name: "D_pixel 0.5/0.2/0.1, D_depth 0.005/0.002/0.001"
        override: ["gc={pixel_thresh:[0.5,0.2,0.1],depth_thresh:[0.005,0.002,0.001]}"]
        paper: {acc: null, comp: null, overall: 0.3015}
    notes:
      - The paper prints only the overall score of each row; accuracy and completeness are null.

  table6:
    title: The GC penalty and the other modifications as plug-ins (DTU)
    numbering: arXiv Table 6 (WACV Table 7)
    benchmark: dtu
    experiment: dtu_ablation
    sweep: table6
    protocol: dtu
    tiny: {size: tiny, protocol: dtu_tiny, overrides: *tiny_epochs}
    metrics:
      overall: {label: overall, unit: mm, better: lower}
      epoch: {label: optimal epoch, unit: epochs, better: lower}
    rows:
      - {name: CasMVSNet (L1), override: [+pipeline=casmvsnet], paper: {overall: 0.355, epoch: 16}}
      - {name: CasMVSNet + Other, override: [+pipeline=casmvsnet_other], paper: {overall: 0.357, epoch: 16}}
      - {name: CasMVSNet + GC, override: [+pipeline=casmvsnet_gc], paper: {overall: 0.335, epoch: 11}}
      - {name: TransMVSNet (focal), override: [+pipeline=transmvsnet], paper: {overall: 0.305, epoch: 16}}
      - {name: TransMVSNet + Other, override: [+pipeline=transmvsnet_other], paper: {overall: 0.322, epoch: 16}}
      - {name: TransMVSNet + GC, override: [+pipeline=transmvsnet_gc], paper: {overall: 0.303, epoch: 8}}
      - {name: TransMVSNet-B (cross-entropy), override: [+pipeline=transmvsnet_b],
         paper: {overall: 0.332, epoch: 16}}
      - name: TransMVSNet-B + Other (GC-MVSNet without GC)
        override: [+pipeline=gcmvsnet_no_gc]
        paper: {overall: 0.328, epoch: 16}
        note: "our GC-MVSNet network without the GC penalty, so that it differs from the GC-MVSNet row by GC
          alone (TransMVSNet-B with model.feature=deformable model.norm=gn_ws would also keep TransMVSNet's
          view-weight network and its DIR 4/1/0.5)"
      - {name: TransMVSNet-B + GC, override: [+pipeline=transmvsnet_b_gc], paper: {overall: 0.298, epoch: 8}}
      - {name: GC-MVSNet, override: [+pipeline=gcmvsnet], paper: {overall: 0.295, epoch: 9}}
    notes:
      - "\"Other\" is the paper's §3.4, its other modifications: the deformable-convolution FPN with GroupNorm
        and weight standardisation (model.feature=deformable model.norm=gn_ws; conf/pipeline/*_other.yaml)."
      - "Each row trains its pipeline's schedule (conf/pipeline/): CasMVSNet's and TransMVSNet's rows their
        public scripts' 16 epochs (lr halved after 10, 12, 14 and after 6, 8, 12), GC-MVSNet's rows 16
        epochs of the experiment dtu_ablation; the epoch column is the best of them."

  dir:
    title: Test-time depth-interval ratios (DTU), ξp in [1, 3]
    numbering: supplement, DIR table
    benchmark: dtu
    experiment: null
    checkpoint: [gc.max_penalty=3]
    sweep: dir
    protocol: dtu
    tiny: {size: tiny, protocol: dtu_tiny}
    metrics: *dtu_metrics
    rows:
      - {name: "ξp in [1, 3], DIR 2.0/0.8/0.40 (training)", override: ["protocol.depth_interval_ratios=[2.0,0.8,0.4]"],
         paper: {acc: 0.338, comp: 0.269, overall: 0.3035}}
      - {name: "ξp in [1, 3], DIR 2.0/0.7/0.35", override: ["protocol.depth_interval_ratios=[2.0,0.7,0.35]"],
         paper: {acc: 0.343, comp: 0.264, overall: 0.3035}}
      - {name: "ξp in [1, 3], DIR 2.0/0.7/0.30", override: ["protocol.depth_interval_ratios=[2.0,0.7,0.3]"],
         paper: {acc: 0.331, comp: 0.27, overall: 0.3005}}
      - {name: "ξp in [1, 3], DIR 1.6/0.7/0.30 (the test setting)", override: ["protocol.depth_interval_ratios=[1.6,0.7,0.3]"],
         paper: {acc: 0.329, comp: 0.271, overall: 0.300}}
    notes:
      - "No training: every job tests one given checkpoint, which must be a ξp in [1, 3] model as in the paper
        (trained with gc.max_penalty=3, e.g. the ξp in [1, 3] job of table3):
        `python -m gcmvs.experiments run dir protocol.ckpt_path=CKPT protocol.scenes_root=...
        protocol.gt_root=...`. Stage 1 always spans the whole depth range (its ratio has no effect, as in
        the reference)."
