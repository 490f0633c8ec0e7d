# eOGM pipeline settings of the paper's datasets. Every setting, its default and its source
# (the heading of docs/decisions.md that gives it) are fields of EogmConfig in
# dpocc/eogm/config.py, the structured config of the `eogm` node (dpocc.schema); this preset
# keeps those defaults but one, below. `python -m dpocc.generate --cfg job` prints them all.

# Kerb step: max_step is the height-difference test's threshold of the ground segmentation;
# null = flatness (the released code's single s = 0.12 m, EogmConfig's default). A kerb higher
# than it stops the growth, so everything beyond it (a raised sidewalk) is not ground. [dpocc]
# departure: 0.2 m, so 0.15 m kerbs (real streets and the simulator) keep the sidewalk as ground;
# the kerb face itself and anything taller (a car, a wall) stay obstacles. Set null for the
# released code's single threshold (docs/eogm.md).
ground:
  max_step: 0.2
