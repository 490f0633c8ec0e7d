# The embedded synthetic data source: a procedural city, traffic and a Waymo-TOP-like LiDAR.
# hydra.utils.instantiate(cfg.source) -> dpocc.sources.sim.SimSource. Documentation:
# docs/simulator.md. Ranges are [low, high] pairs drawn per segment, street or agent.
_target_: dpocc.sources.sim.SimSource
num_segments: 10
seed: 0
frames_per_segment: 200          # 20 s at 10 Hz, like a Waymo segment (paper, IV-A)

scene:
  block_length_m: [60.0, 130.0]  # curb-to-curb distance between cross streets
  lane_count_weights: [0.35, 0.45, 0.2]   # 1, 2, 3 lanes per direction
  lane_width_m: [3.2, 3.7]
  parking_prob: 0.6              # street has a parking lane on both sides
  parking_width_m: 2.4
  parking_occupancy: [0.3, 0.9]  # fraction of parking slots with a parked (labelled) car
  sidewalk_width_m: [3.6, 6.0]   # >= 3.6: two walking lanes, furniture and standing strips
  curb_height_m: 0.15            # sidewalks and lots above the carriageway
  ground_slope_max: 0.02         # slight slope of the ground plane (rise over run)
  ground_undulation_m: 0.04      # smooth undulation amplitude
  block_style_weights: {downtown: 0.35, residential: 0.35, industrial: 0.15, park: 0.15}
  left_turn_prob: 0.6            # intersection has protected left-turn phases
  ped_crossing_prob: 0.7         # intersection has signalled crosswalks
  green_s: [12.0, 20.0]          # straight-through phases
  turn_green_s: [4.0, 6.0]       # turning phases
  clearance_s: [2.0, 3.0]        # all-red after each phase
  decoration_radius_m: 100.0     # scenery built this close to the ego's path (LiDAR: 75 m)

agents:
  vehicle_density_per_km: [10.0, 35.0]     # per km of lane
  pedestrian_density_per_km: [10.0, 70.0]  # per km of sidewalk
  cyclist_density_per_km: [0.0, 4.0]       # per km of street
  active_radius_m: 110.0         # simulated neighbourhood around the ego
  spawn_min_radius_m: 85.0       # agents appear / vanish only beyond the 75 m LiDAR range
  warmup_s: 5.0                  # traffic runs before the first frame
  vehicle:
    speed_factor: [0.7, 1.2]     # desired speed / street limit (limits 8.5-16.5 m/s)
    max_speed: 20.0
    max_accel: 2.5
    comfortable_decel: 2.5
    max_decel: 6.0
    max_yaw_rate: 0.8            # rad/s
    max_lateral_accel: 3.0
    time_headway_s: [1.0, 1.8]
    min_gap: 2.0
    long_vehicle_fraction: 0.07  # trucks and buses (never turn)
  pedestrian:
    speed: [0.9, 1.6]
    max_speed: 2.5
    max_accel: 1.0
    comfortable_decel: 1.5
    max_decel: 3.0
    max_yaw_rate: 3.0
    max_lateral_accel: 3.0
    time_headway_s: [0.6, 1.0]
    min_gap: 0.4
    pause_rate_per_s: 0.03       # spontaneous stops while walking
    pause_s: [2.0, 10.0]
    standing_fraction: 0.3       # stand still the whole segment
  cyclist:
    speed: [3.5, 7.0]
    max_speed: 9.0
    max_accel: 1.2
    comfortable_decel: 2.0
    max_decel: 4.0
    max_yaw_rate: 1.2
    max_lateral_accel: 2.5
    time_headway_s: [1.0, 1.5]
    min_gap: 1.5
  ego:
    speed_factor: [0.4, 1.1]     # desired speed / street limit, redrawn every speed_change_s
    speed_change_s: [3.0, 8.0]
    stop_prob: 0.1               # at a change: stop for stop_s
    stop_s: [2.0, 5.0]
    turn_weights: [0.6, 0.25, 0.15]   # straight, right, left at intersections
    stationary_prob: 0.05        # parked for the whole segment
    max_accel: 2.0
    comfortable_decel: 2.5
    max_decel: 6.0
    time_headway_s: [1.2, 1.8]
    min_gap: 2.5

# The Waymo TOP's beams and mounting: docs/decisions.md, "TOP LiDAR calibration" and "Simulator".
lidar:
  beams: 64                      # Waymo TOP
  columns: 2650                  # Waymo TOP range image width
  inclination_min_deg: -17.6     # lowest beam
  inclination_max_deg: 2.4       # highest beam; the real TOP reaches +2.5
  mount_xyz: [1.43, 0.0, 2.184]  # TOP position in the vehicle frame
  mount_yaw_deg: 148.0           # TOP yaw in the vehicle frame
  max_range_m: 75.0              # TOP range
  range_noise_m: 0.02            # Gaussian range noise (sigma)
  dropout_prob: 0.02             # random lost returns
  far_dropout_prob: 0.15         # extra loss at max range, growing as range^4
  rolling_shutter: true          # per-column poses while the ego moves
  label_range_m: 75.0
  label_min_points: 1            # objects without LiDAR returns are not labelled
