# two_gates with gate_b moved 0.9 m sideways and yawed 18 deg: the circuit's
# second half is no longer one straight line (issue 12).
#
#   x = -5 wall     gate_b (-2.5, +0.9), yaw 198     start (0,0)   gate_a (+1.5, 0)   x = +4 wall
#
# Start: the sitl.start defaults, (0, 0) facing +x, gate_a's front 1.5 m
# ahead. After gate_a the drone turns 180 deg at x ~ 1.8 and sees gate_b
# ~12 deg right of the image centre, 4.4 m away and turned 30 deg from the
# line of sight: its standoff (1.1 m out on its axis) is at ~(-1.45, 1.24),
# 1.2 m to the side of the straight line. The view slides and yaws onto
# that axis with gate_b near the image edge (corners leave the crop and
# come back). After gate_b (passed along 198 deg) and the turn the drone
# faces ~18 deg and gate_a lies ~29 deg to its right, outside the ~51 deg
# crop: found only by a search towards the right.
description: two gates, the second 0.9 m off the first one's axis and yawed 18 deg
seed: 1
room:
  size_m: [9.0, 5.0, 3.0]
  origin_m: [-0.5, 0.0]          # the room spans x -5..4, y -2.5..2.5
  floor: {color: [0.55, 0.5, 0.45], texture: noise, texture_scale_m: 0.08}
  walls: {color: [0.66, 0.67, 0.7], texture: noise, texture_scale_m: 0.3}
  ceiling: {color: [0.93, 0.93, 0.93], texture: none}
gates:
  - name: gate_a
    position_m: [1.5, 0.0]
    yaw_deg: 0                   # passed forwards along +x
    opening_m: [0.8, 0.8]
    centre_height_m: 1.0
    bar_m: 0.05
    legs: true
    surface: {color: [1.0, 0.75, 0.1], texture: none}
  - name: gate_b
    position_m: [-2.5, 0.9]
    yaw_deg: 198                 # passed forwards along 198 deg (-x, turned 18 deg towards -y)
    opening_m: [0.8, 0.8]
    centre_height_m: 1.0
    bar_m: 0.05
    legs: true
    surface: {color: [1.0, 0.75, 0.1], texture: none}
objects:
  - name: cabinet
    shape: box
    position_m: [-0.5, 2.15, 0.45]  # against the +y wall, clear of gate_b's approach (y <= 1.3)
    size_m: [1.2, 0.5, 0.9]
    surface: {color: [0.3, 0.35, 0.45], texture: none}
  - name: crate
    shape: box
    position_m: [3.0, -1.7, 0.25]
    size_m: [0.5, 0.5, 0.5]
    yaw_deg: 20
    surface: {color: [0.7, 0.55, 0.35], texture: stripes, texture_scale_m: 0.05}
  - name: bin
    shape: cylinder
    position_m: [-1.0, -1.8, 0.35]
    size_m: [0.2, 0.7]             # radius, height
    surface: {color: [0.2, 0.2, 0.2], texture: none}
