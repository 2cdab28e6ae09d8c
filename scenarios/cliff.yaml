# Cliff climbing (paper, Experiment A): a 1.7 m wall with a bar along its top edge, CubiX in front,
# one flying anchor. Schema: scenarios/README.md (units in the field names; angles in degrees).
name: cliff
description: >
  A cliff block 1.7 m high, its face 1.2 m in front of CubiX; a bar on two short posts runs along
  the top edge, 0.2 m back from the face and 0.45 m above the top (a railing the anchor can fly
  under). One anchor ties a wire to it.
robot:
  size_m: 0.4
  mass_kg: 8.0
  xy_m: [0.8, 0.0]  # 1.2 m from the face: the slack wire lying on the ground to the bar fits in 5.3 m
  yaw_deg: 0.0
  camera_mount:
    tilt_init_deg: 30.0
helipads:
  initial: folded
drones:
  pads: [0]
environment:
  boxes:
    - name: cliff
      kind: wall
      center_m: [2.6, 0.0, 0.85]   # face at x = 2.0, 1.2 m deep
      size_m: [1.2, 4.0, 1.7]
      texture: checker
      texture_tile_m: 0.3
  bars:
    - name: cliff_bar
      p0_m: [2.2, -0.6, 2.15]
      p1_m: [2.2, 0.6, 2.15]
      radius_m: 0.02
      target: true
      posts: {base_z_m: 1.7, radius_m: 0.025}
  clutter:
    - {name: rock_a, shape: sphere, center_m: [1.3, -1.0, 0.12], size_m: [0.24, 0.24, 0.24]}
    - {name: crate_a, shape: box, center_m: [1.6, 1.2, 0.15], size_m: [0.3, 0.25, 0.3], yaw_deg: 20}
    - {name: pipe_a, shape: capsule, center_m: [1.0, 0.9, 0.04], size_m: [0.08, 0.08, 0.6]}
  random_clutter: {count: 3, ring_m: [1.0, 3.5], size_m: [0.08, 0.3]}
  lighting: {count: 2, elevation_deg: 55.0}
