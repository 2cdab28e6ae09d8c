# Multiple wires (paper, Experiment C): four bars on posts, two in front of CubiX and two behind;
# four flying anchors, one per helipad. Schema: scenarios/README.md.
name: four_frames
description: >
  Four frames (a bar on two posts, 1.8 m high) at x = ±2.0 m, y = ±0.8 m around CubiX; the bars run
  along y. Four anchors, one on each helipad.
robot:
  mass_kg: 8.0
  xy_m: [0.0, 0.0]
  camera_mount:
    tilt_init_deg: 25.0
helipads:
  initial: folded
drones:
  pads: [0, 1, 2, 3]
environment:
  bars:
    - {name: bar_front_left, center_m: [2.0, 0.8, 1.8], yaw_deg: 90.0, length_m: 1.0, radius_m: 0.02, posts: {radius_m: 0.03}}
    - {name: bar_front_right, center_m: [2.0, -0.8, 1.8], yaw_deg: 90.0, length_m: 1.0, radius_m: 0.02, posts: {radius_m: 0.03}}
    - {name: bar_rear_left, center_m: [-2.0, 0.8, 1.8], yaw_deg: 90.0, length_m: 1.0, radius_m: 0.02, posts: {radius_m: 0.03}}
    - {name: bar_rear_right, center_m: [-2.0, -0.8, 1.8], yaw_deg: 90.0, length_m: 1.0, radius_m: 0.02, posts: {radius_m: 0.03}}
  posts:
    - {name: lamp_post, xy_m: [3.2, 2.4], height_m: 2.2, radius_m: 0.04}
  boxes:
    - {name: back_wall, kind: wall, center_m: [0.0, 4.5, 1.0], size_m: [8.0, 0.2, 2.0], texture: gradient, texture_tile_m: 2.0}
  clutter:
    - {name: crate_a, shape: box, center_m: [1.2, -1.6, 0.15], size_m: [0.3, 0.3, 0.3], yaw_deg: 10}
    - {name: pipe_a, shape: capsule, center_m: [-1.2, 1.6, 0.04], size_m: [0.07, 0.07, 0.8], yaw_deg: 80}
    - {name: drum_a, shape: cylinder, center_m: [-1.4, -1.8, 0.2], size_m: [0.3, 0.3, 0.4]}
  random_clutter: {count: 4, ring_m: [1.2, 4.0], size_m: [0.08, 0.3]}
  lighting: {count: 3, elevation_deg: 50.0}
