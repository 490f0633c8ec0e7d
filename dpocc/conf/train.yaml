# Training entry point: python -m dpocc.train [group=option ...] [key=value ...]
# Groups: data, model, size, module, stage, loss, trainer, logger, callbacks, experiment, debug.
defaults:
  - _self_
  - data: shards
  - model: double_prong
  # The networks' widths: paper (the default, dpocc/conf/model/*.yaml as they are), demo or
  # tiny; the widths of each network at each size are dpocc/conf/model_size/<size>/<model>.yaml.
  - size: paper
  - model_size@model: ${size}/${model}
  - module: forecaster   # the LightningModule: optimizer and scheduler (module.optimizer.*)
  - stage: one_step
  - loss: paper
  - trainer: cpu
  - logger: tensorboard
  - callbacks: default
  - experiment: null
  - debug: null
  - override hydra/job_logging: stdout   # no train.log: Lightning prints to the console itself

seed: 0
# CPU threads of torch: auto picks the faster count from measured training steps and changes it
# when the machine gets busy (dpocc/threads.py); an integer fixes it (bit-reproducible on CPU).
threads: auto
# Where this run writes config.yaml, checkpoints/, tb/ and metrics.json. Under Hydra it is the
# job's output directory (hydra.run.dir / hydra.sweep.subdir below). A directory that already
# holds a run is refused: resume it, or choose another.
run_dir: ${hydra:runtime.output_dir}
# Stage 2 starts from a stage-1 checkpoint: network weights only.
init_from: null
# Train several stages in one job, e.g. stages=[one_step,recursive]: each in <run_dir>/<stage>/,
# each after the first from the previous one's best checkpoint (dpocc.train.train_stages). In a
# -m sweep every job trains both stages; run again into the same directory, a job resumes.
stages: null
# Continue a stopped run: its directory (the newest of checkpoints/last.ckpt and
# interrupted.ckpt is used) or one checkpoint file in it. Every setting comes from the run's
# config.yaml; overrides may change only the number of epochs and how this machine runs it
# (dpocc.resume.CHANGEABLE_ON_RESUME), any other is refused.
resume: null
# Not used: resume=<run dir> replaces it (a value is refused with that message).
ckpt_path: null
# Evaluate the best checkpoint on the test split after training.
test_after_fit: true
# Log a predicted-vs-true OGM figure of a fixed validation window every N epochs (0: never).
figure_every_n_epochs: 5
# What the run returns to a sweeper (hydra/sweeper=optuna minimises it): a validation metric,
# val/mse, val/dynamic_mse, val/dynamic_cell_mse or val/is, at the last validation epoch.
objective: val/mse

hydra:
  help:  # --help: this entry point's own groups (dpocc/cli.py), then the config
    app_name: dpocc-train
    header: |-
      dpocc-train (python -m dpocc.train): train one network in one stage.
      python -m dpocc.train [group=option ...] [key=value ...]; -m for a sweep, e.g.
      python -m dpocc.train -m model=double_prong,prednet size=tiny loss.alpha=1,10
    template: |-
      ${hydra.help.header}

      == Configuration groups ==
      Compose the configuration from these groups (group=option)

      ${dpocc.groups:train}

      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
  run:
    # resume=<run> trains in that run's directory
    dir: ${dpocc.run_dir:${resume},'runs/${hydra:runtime.choices.model}/${stage.name}/${now:%Y-%m-%d_%H-%M-%S}'}
  output_subdir: null   # no .hydra/: config.yaml is the run's record
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    # <job number>_<the overrides the sweep varies>, short and without paths (dpocc.train._job_name)
    subdir: ${dpocc.job_name:${hydra.job.num},${hydra.overrides.task}}
  job:
    config:
      override_dirname:
        # values with a "/" would make sub-directories; the job number keeps names unique
        exclude_keys: [init_from, ckpt_path, resume, data.root, run_dir, hydra.run.dir, experiment, objective, stages]
