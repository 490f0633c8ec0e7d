# The narrowest widths that keep every code path (all layers, both prongs, the GHU, the MIM
# blocks): smoke runs and sweeps of the whole chain in seconds, e.g.
#   python -m dpocc.train -m model=double_prong,prednet size=tiny
# The widths of each network: dpocc/conf/model_size/tiny/<model>.yaml.
name: tiny
