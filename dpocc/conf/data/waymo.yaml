# eOGM windows generated from the Waymo Open Dataset v2:
#   python -m dpocc.generate source=waymo source.root=<v2 root> out_dir=data/waymo
defaults:
  - shards
root: data/waymo
