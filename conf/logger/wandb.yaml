# Offline by default (sync later with `wandb sync ${paths.output_dir}/wandb`); logger.wandb.mode=online to
# stream. `mode` goes to wandb.init (Lightning's offline=True would set WANDB_MODE for the whole process).
# id null: the run folder's own id (made once, kept in wandb_id.txt), resumed with resume=allow, so a run
# continued in its folder (SLURM requeue, the same command again) logs into the same wandb run and every sweep
# job (its own folder) into its own.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  save_dir: ${paths.output_dir}
  project: gcmvs
  name: ${hydra:job.override_dirname}
  group: ${task_name}
  tags: ${tags}
  mode: offline
  log_model: false
  id: null
  resume: allow
