# Dataset generation: python -m dpocc.generate [group=option ...] [key=value ...]
# Groups: source (where Frames come from), grid (eOGM grid), eogm (pipeline settings).
# Every setting, its default and its documentation are fields of GenerateConfig and
# DatasetConfig in dpocc/schema.py, the structured config this file extends (out_dir, overwrite,
# workers, progress, shard=i/n, merge, dataset.*); the groups add source.* (SimConfig for sim),
# grid.* and eogm.* (EogmConfig). `python -m dpocc.generate --cfg job` prints them all.
defaults:
  - /schema/generate@_here_
  - _self_
  - source: sim
  - grid: paper
  - eogm: paper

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
