# eOGM pipeline settings (dpocc/eogm/pipeline.py, EogmConfig). Values from SPEC sections 1-3.

# SPEC 3.1 [code]: keep points with z < 3.0 m (vehicle frame).
max_height: 3.0

# SPEC 3.2 [paper]: an object moves when its box centre moves (2-D, same frame) by more than
# this many metres between consecutive frames: 1.4 m/s (vehicles) and 0.8 m/s (pedestrians,
# cyclists; also unknown type) at 10 Hz. null: never moving (signs).
moving_thresholds:
  vehicle: 0.14
  pedestrian: 0.08
  cyclist: 0.08
  unknown: 0.08
  sign: null

# SPEC 3.3 [code]: moving boxes are enlarged by 0.4 m in length and in width (not height).
box_enlarge: 0.4

# SPEC 1 [code]: ego footprint [x_min, x_max, y_min, y_max] in metres; its cells get m(O) = 1.
ego_footprint: [-0.8, 4.371, -1.0, 1.0]

# SPEC 3.4: region-growing ground segmentation. cell 1/3 m and s = 0.12 m [code]; the seed is the
# real ground under the sensor [dpocc]: z = 0 in the vehicle frame (origin on the ground, SPEC 1).
# max_step: the height-difference test's threshold; null = flatness (the SPEC's single s). A kerb
# higher than it stops the growth, so everything beyond it (a raised sidewalk) is not ground.
# [dpocc] departure: 0.2 m, so 0.15 m kerbs (real streets and the simulator) keep the sidewalk as
# ground; the kerb face itself and anything taller (a car, a wall) stay obstacles. Set null for
# the SPEC's single threshold (docs/eogm.md).
ground:
  cell: 0.3333333333333333
  flatness: 0.12
  max_step: 0.2
  seed_z: 0.0

# SPEC 2 [code]: measurement masses 0.95 occupied / 0.95 free / vacuous unknown; ego 1.0 (SPEC 1).
# azimuth_bins: rays are grouped in this many azimuth bins (null: one per range-image column).
# miss_range: 2-D length of a beam without a return (null: to the grid border, SPEC 3.5).
measurement:
  occupied_mass: 0.95
  free_mass: 0.95
  ego_mass: 1.0
  azimuth_bins: null
  miss_range: null

# SPEC 2 [code]: information aging, m -> 0.9 m before combining with the new measurement.
alpha: 0.9
# SPEC 3.6 [dpocc]: backward resampling of the previous posterior (bilinear or nearest).
interpolation: bilinear
