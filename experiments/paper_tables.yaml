# The paper's tables (GC-MVSNet, Vats et al., WACV 2024), typed in from the arXiv version, and how each row is
# reproduced. Read by `python -m gcmvs.experiments run|collect TABLE` (src/gcmvs/experiments/tables.py checks it).
#
# Per table:
#   title, numbering      what the table is; the arXiv numbering (the WACV camera-ready numbers differ)
#   benchmark             dtu | blendedmvs | tnt: what each job evaluates after training
#   experiment            `+experiment=` of the real run (conf/experiment/); null: no training (test-time sweep)
#   sweep                 `+sweep=` (conf/sweep/): one Hydra multirun job per row, in the same order; null: 1 job
#   evaluation            `+evaluation=` of the real run (conf/evaluation/: test set, fusion, scoring)
#   tiny                  the CPU-sized synthetic variant: `+size=` (training) and `+evaluation=`
#   metrics               name -> label, unit, better (lower | higher); the names are the keys of each job's
#                         eval.json "metrics"
#   rows                  in job order: name, override (the command-line override(s) that make this job, as
#                         Hydra writes them into the job's .hydra/overrides.yaml), paper (value per metric;
#                         null = not reported), note
#   notes                 printed under the table
# "epoch" (Tables 4 and 6) is the 1-based epoch of the job's best.ckpt (lowest val/abs_err_mm); the paper
# picks its optimal epoch by the DTU score of every epoch's checkpoint.
version: 1
tables:
  table1:
    title: DTU test set, point clouds
    numbering: arXiv Table 1 (WACV Table 1)
    benchmark: dtu
    experiment: dtu_m8
    sweep: null
    evaluation: dtu
    tiny: {size: tiny, evaluation: dtu_tiny}
    metrics: &dtu_metrics
      acc: {label: accuracy, unit: mm, better: lower}
      comp: {label: completeness, unit: mm, better: lower}
      overall: {label: overall, unit: mm, better: lower}
    rows:
      - name: GC-MVSNet
        override: []
        paper: {acc: 0.330, comp: 0.260, overall: 0.295}
    notes:
      - "The paper also reports a scan-specific fusion variant: acc 0.323, comp 0.255, overall 0.289 mm. Its
        per-scan fusion settings are not published, so it has no row here."

  table2:
    title: BlendedMVS validation set, depth maps
    numbering: arXiv Table 2 (WACV Table 2)
    benchmark: blendedmvs
    experiment: bld_finetune
    sweep: null
    evaluation: blendedmvs
    tiny: {size: tiny_blendedmvs, evaluation: blendedmvs_tiny}
    metrics:
      epe: {label: EPE, unit: depth intervals, better: lower}
      e1: {label: e1, unit: "%", better: lower}
      e3: {label: e3, unit: "%", better: lower}
    rows:
      - name: GC-MVSNet
        override: []
        paper: {epe: 0.48, e1: 0.89, e3: 0.97}
    notes:
      - "Paper values as printed in the WACV version, in the paper's own convention. Ours: e1 / e3 are the
        percentage of pixels with an error ABOVE 1 / 3 depth intervals (lower is better). The printed 0.89 /
        0.97 look like the fractions BELOW (the reference logs those), i.e. about 11 % / 3 % in our convention."

  tnt:
    title: Tanks and Temples, F-score per scene
    numbering: arXiv Table (Tanks and Temples; WACV Table 3)
    benchmark: tnt
    experiment: tnt_finetune
    sweep: null
    evaluation: tnt
    tiny: {size: tiny_blendedmvs, evaluation: tnt_tiny}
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
      - "The eight intermediate scores as typed in average 62.78, the printed mean is 62.74: one of them may
        be mistyped (to check against the paper). The six advanced scores average 38.735 (printed 38.74)."

  table3:
    title: Range of the GC penalty ξp (DTU)
    numbering: arXiv Table 3 (WACV Table 4)
    benchmark: dtu
    experiment: dtu_m8
    sweep: table3
    evaluation: dtu
    tiny: {size: tiny, evaluation: dtu_tiny}
    metrics: *dtu_metrics
    rows:
      - {name: "ξp in [1, 2]", override: [gc.max_penalty=2], paper: {acc: 0.330, comp: 0.260, overall: 0.295}}
      - {name: "ξp in [1, 3]", override: [gc.max_penalty=3], paper: {acc: 0.331, comp: 0.270, overall: 0.3005}}

  table4:
    title: Number of GC source views M (DTU)
    numbering: arXiv Table 4 (WACV Table 5)
    benchmark: dtu
    experiment: dtu_m8
    sweep: table4
    evaluation: dtu
    tiny: {size: tiny, evaluation: dtu_tiny}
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
    experiment: dtu_m8
    sweep: table5
    evaluation: dtu
    tiny: {size: tiny, evaluation: dtu_tiny}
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
      - Only the overall score of each row was typed in from the paper; accuracy and completeness are null.

  table6:
    title: The GC penalty as a plug-in (DTU)
    numbering: arXiv Table 6 (WACV Table 7)
    benchmark: dtu
    experiment: dtu_m8
    sweep: table6
    evaluation: dtu
    tiny: {size: tiny, evaluation: dtu_tiny}
    metrics:
      overall: {label: overall, unit: mm, better: lower}
      epoch: {label: epochs, unit: epochs, better: lower}
    rows:
      - {name: CasMVSNet (smooth-L1), override: [+pipeline=casmvsnet], paper: {overall: 0.355, epoch: 16}}
      - {name: CasMVSNet + GC, override: [+pipeline=casmvsnet_gc], paper: {overall: 0.335, epoch: 11}}
      - {name: TransMVSNet (focal), override: [+pipeline=transmvsnet], paper: {overall: 0.305, epoch: 16}}
      - {name: TransMVSNet + GC, override: [+pipeline=transmvsnet_gc], paper: {overall: 0.303, epoch: 8}}
      - {name: TransMVSNet-B (cross-entropy), override: [+pipeline=transmvsnet_b],
         paper: {overall: 0.332, epoch: 16}}
      - {name: TransMVSNet-B + GC, override: [+pipeline=transmvsnet_b_gc], paper: {overall: 0.298, epoch: 8}}
      - name: GC-MVSNet without GC
        override: [+pipeline=gcmvsnet_no_gc]
        paper: {overall: null, epoch: null}
        note: not a row of the paper (its ablation baseline)
      - {name: GC-MVSNet, override: [+pipeline=gcmvsnet], paper: {overall: 0.295, epoch: 9}}
    notes:
      - "The paper's rows \"CasMVSNet + the other loss\" (0.357 mm, 16 epochs), \"TransMVSNet + the other
        loss\" (0.322 mm, 16) and \"TransMVSNet-B + the other loss\" (0.328 mm, 16) swap the network's loss
        without GC; they have no pipeline in conf/pipeline/ (docs/models.md), so no job here."

  dir:
    title: Test-time depth-interval ratios (DTU)
    numbering: supplement, DIR table
    benchmark: dtu
    experiment: null
    sweep: dir
    evaluation: dtu
    tiny: {size: tiny, evaluation: dtu_tiny}
    metrics: *dtu_metrics
    rows:
      - {name: "DIR 1.6/0.7/0.3 (the reference test script)", override: ["evaluation.depth_interval_ratios=[1.6,0.7,0.3]"],
         paper: {acc: null, comp: null, overall: null}}
      - {name: "DIR 2.0/0.8/0.4 (training)", override: ["evaluation.depth_interval_ratios=[2.0,0.8,0.4]"],
         paper: {acc: null, comp: null, overall: null}}
      - {name: "DIR 1.6/0.8/0.4", override: ["evaluation.depth_interval_ratios=[1.6,0.8,0.4]"],
         paper: {acc: null, comp: null, overall: null}}
      - {name: "DIR 1.6/0.6/0.2", override: ["evaluation.depth_interval_ratios=[1.6,0.6,0.2]"],
         paper: {acc: null, comp: null, overall: null}}
      - {name: "DIR 1.6/0.5/0.25", override: ["evaluation.depth_interval_ratios=[1.6,0.5,0.25]"],
         paper: {acc: null, comp: null, overall: null}}
    notes:
      - "The supplement's numbers are not available to us: every paper value is null, and the rows are our
        choice of ratios around the reference test script's. Stage 1 always spans the whole depth range (its
        ratio has no effect, as in the reference). No training: every job tests one given checkpoint
        (evaluation.ckpt_path=...)."
