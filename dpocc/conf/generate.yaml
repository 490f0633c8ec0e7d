# Dataset generation: python -m dpocc.generate [group=option ...] [key=value ...]
# Groups: source (where Frames come from), grid (eOGM grid), eogm (pipeline settings).
defaults:
  - _self_
  - source: sim
  - grid: paper
  - eogm: paper

# Dataset directory (manifest.json + segments/). dpocc/conf/data/shards.yaml reads data/sim.
out_dir: data/${hydra:runtime.choices.source}
# Regenerate every segment and the manifest; otherwise finished segments are kept and a run
# with other settings is refused.
overwrite: false
# Worker processes across segments (spawned); 0 runs in this process.
workers: 0
# rich progress bar on stderr.
progress: true
# One generation split across jobs sharing out_dir (a SLURM array, a multirun; docs/cluster.md,
# "Generating a dataset on many machines"). shard=i/n: this job is job i of n (0-based) and
# generates the segments whose index in the source's order is i modulo n; it writes no manifest
# and prints the command that finishes the dataset. null: every segment, then the manifest.
shard: null
# true: generate nothing; check that every segment is there, sound and made with these settings
# (the jobs' overrides, without shard), then write the manifest, the same as an unsplit run's.
merge: false

# Sequences and splits (docs/decisions.md, "Sequences and splits").
dataset:
  # 20 consecutive frames (2 s at 10 Hz): 5 inputs + 15 predicted [paper].
  sequence_length: 20
  # Splits are by segment [code]; a seeded shuffle, then these fractions.
  split:
    seed: 0
    fractions: {train: 0.7, val: 0.1, test: 0.2}
  # Training windows lie in runs of >= min_run consecutive frames with a non-empty dynamic mask
  # and never cross a run [code]; min_run null = sequence_length (20). stride between starts.
  train: {stride: 1, min_run: null}
  # Validation windows overlap [code] (the paper uses the first 780, see
  # dpocc/conf/data/shards.yaml).
  val: {stride: 1}
  # Test windows do not overlap [code]: stride null = sequence_length.
  test: {stride: null}

hydra:
  help:  # --help: this entry point's own groups (dpocc/cli.py), then the config
    app_name: dpocc-generate
    header: |-
      dpocc-generate (python -m dpocc.generate): eOGM shards from a LiDAR source.
      python -m dpocc.generate [group=option ...] [key=value ...]
    template: |-
      ${hydra.help.header}

      == Configuration groups ==
      Compose the configuration from these groups (group=option)

      ${dpocc.groups:generate}

      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
  run:
    dir: outputs/generate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
