# eOGM pipeline settings (dpocc/eogm/pipeline.py, EogmConfig). Each comment below starts with
# the heading of docs/decisions.md that gives the value and its source.

# Height filter [code]: keep points with z < 3.0 m (vehicle frame).
max_height: 3.0

# Moving objects [paper]: an object moves when its box centre moves (2-D, same frame) by more
# than this many metres between consecutive frames: 1.4 m/s (vehicles) and 0.8 m/s (pedestrians,
# cyclists; also unknown type) at 10 Hz. null: never moving (signs).
moving_thresholds:
  vehicle: 0.14
  pedestrian: 0.08
  cyclist: 0.08
  unknown: 0.08
  sign: null

# Dynamic points and mask [code]: moving boxes are enlarged by 0.4 m in length and in width
# (not height).
box_enlarge: 0.4

# Ego footprint [code]: [x_min, x_max, y_min, y_max] in metres; its cells get m(O) = 1.
ego_footprint: [-0.8, 4.371, -1.0, 1.0]

# Ground segmentation: region growing, cell 1/3 m and s = 0.12 m [code]; the seed is the real
# ground under the sensor [dpocc]: z = 0 in the vehicle frame (origin on the ground,
# "Vehicle frame and cell indexing").
# Kerb step: max_step is the height-difference test's threshold; null = flatness (the released
# code's single s). A kerb higher than it stops the growth, so everything beyond it (a raised
# sidewalk) is not ground. [dpocc] departure: 0.2 m, so 0.15 m kerbs (real streets and the
# simulator) keep the sidewalk as ground; the kerb face itself and anything taller (a car, a
# wall) stay obstacles. Set null for the released code's single threshold (docs/eogm.md).
ground:
  cell: 0.3333333333333333
  flatness: 0.12
  max_step: 0.2
  seed_z: 0.0

# Measurement masses [code]: 0.95 occupied / 0.95 free / vacuous unknown; ego 1.0 ("Ego footprint").
# Free space: azimuth_bins, rays are grouped in this many azimuth bins (null: one per range-image
# column); miss_range, the 2-D length of a beam without a return (null: to the grid border).
measurement:
  occupied_mass: 0.95
  free_mass: 0.95
  ego_mass: 1.0
  azimuth_bins: null
  miss_range: null

# Information aging [code]: m -> 0.9 m before combining with the new measurement.
alpha: 0.9
# Temporal fusion [dpocc]: backward resampling of the previous posterior (bilinear or nearest).
interpolation: bilinear
