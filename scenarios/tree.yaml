# Outdoor tree (paper, Experiment B): a trunk with several branches at various angles; one roughly
# horizontal target branch, neighbours close enough to be obstacles; one flying anchor.
# Schema: scenarios/README.md.
name: tree
description: >
  A 4 m trunk 2.6 m in front of CubiX. The target branch leaves it at 1.9 m, nearly horizontal,
  heading back towards CubiX's left; a branch 0.45 m above it and one below it are obstacles the
  anchor can hit (the paper's outdoor failure mode), more branches point away.
robot:
  mass_kg: 8.0
  xy_m: [0.0, 0.0]
  camera_mount:
    tilt_init_deg: 30.0
helipads:
  initial: folded
drones:
  pads: [0]
environment:
  ground: {texture: random, tile_m: 0.6}
  trees:
    - name: oak
      base_xy_m: [2.6, 0.4]
      trunk_height_m: 4.0
      trunk_radius_m: 0.13
      branches:
        - {name: target_limb, height_m: 1.9, azimuth_deg: 150.0, elevation_deg: 4.0, length_m: 1.3, radius_m: 0.045, target: true}
        - {name: upper_limb, height_m: 2.35, azimuth_deg: 135.0, elevation_deg: 18.0, length_m: 1.1, radius_m: 0.04}
        - {name: lower_limb, height_m: 1.45, azimuth_deg: 175.0, elevation_deg: 28.0, length_m: 0.9, radius_m: 0.035}
        - {name: back_limb, height_m: 2.1, azimuth_deg: 20.0, elevation_deg: 35.0, length_m: 1.2, radius_m: 0.05}
        - {name: side_limb, height_m: 2.8, azimuth_deg: -70.0, elevation_deg: 40.0, length_m: 1.0, radius_m: 0.04}
        - {name: top_limb, height_m: 3.3, azimuth_deg: 100.0, elevation_deg: 50.0, length_m: 0.9, radius_m: 0.035}
  clutter:
    - {name: stump, shape: cylinder, center_m: [1.5, -1.2, 0.15], size_m: [0.35, 0.35, 0.3]}
    - {name: stick, shape: capsule, center_m: [1.2, 1.3, 0.03], size_m: [0.05, 0.05, 0.9], yaw_deg: 30}
    - {name: stone, shape: sphere, center_m: [2.0, -0.5, 0.1], size_m: [0.2, 0.2, 0.2]}
  random_clutter: {count: 4, ring_m: [1.0, 4.0], size_m: [0.06, 0.3]}
  lighting: {count: 2, elevation_deg: 60.0}
