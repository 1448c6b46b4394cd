# A room the networks never saw (issue 12, the paper's "unseen room": its CNN
# flew 7 gate passes in 4 min there, no crash): a low seminar room, 7.5 m x
# 5.5 m x 2.5 m, with the lab's gate (same colour, 0.8 m opening) carried in
# and set up on a line 30 deg off the room's x axis, 4 m apart, fronts facing
# each other as in two_gates. No dataset domain draws it
# (gatenav/perception/offline/datasets/domains.py): not the lab (two_gates),
# not the fixed unseen hall, and outside the synthetic rooms' ranges where a
# real room allows it.
#
#   y = +2.75 wall  [bookshelf]      [whiteboard]
#                                                    (gate_a  1.30, 0.75) ->  30 deg
#   x = -4.35 [lockers]            start (0, 0) /^ 30 deg                  x = +3.15 wall
#                  <- (gate_b -2.17, -1.25) 210 deg
#                                  [pillar]        [table]
#   y = -2.75 wall
#
# Start: sitl.start (0, 0), yaw 30 deg (set by configs/experiments/unseen-room.yaml,
# or --set sitl.start.yaw_deg=30): gate_a's front 1.5 m ahead, as in two_gates.
# The circuit is two_gates' turned by 30 deg: through gate_a along 30 deg, on
# 0.3 m, turn 180 deg, gate_b's front ~4.3 m ahead through gate_a's opening,
# through gate_b along 210 deg, on, turn, gate_a through gate_b. Because the
# line is off-axis, the background behind each gate is a room corner (the
# -x/-y corner behind gate_b, the +x/+y corner ~7 deg beside gate_a), not a
# flat wall face-on as in the lab. The turn points (~(1.56, 0.90) and
# ~(-2.43, -1.40)) keep 1.3 m or more to every wall.
#
# Held out (vs the lab two_gates, the unseen hall and the synthetic rooms):
# * size: ceiling 2.5 m, lower than any synthetic room (2.6..3.6 m), the lab
#   (3 m) and the hall (4.5 m); floor plan 7.5 x 5.5 m (lab 9 x 5, hall 12 x 7).
# * surfaces: floor 0.1 m ceramic tiles (synthetic tiles 0.2..0.6 m),
#   terracotta; painted concrete-block walls (bricks, 0.2 m courses; synthetic
#   bricks 0.06..0.15 m) with faint mortar (contrast 0.3, synthetic
#   0.4..1.6); 0.6 m acoustic ceiling tiles at contrast 0.3. The lab is noise
#   on floor and walls, the hall planks and cells: neither family appears here.
# * light (`light:` below, used by the SITL camera): fluorescent panels, i.e. a
#   near-vertical light (elevation ~87 deg; synthetic 35..85, lab default ~67,
#   hall 18) with ambient 0.9 (synthetic 0.45..0.85, lab 0.7, hall 0.35) and
#   diffuse 0.25.
# * distractors of kinds the lab and the hall lack: a bookshelf (1.8 m,
#   striped book spines), a table on four thin legs, a bank of lockers, a
#   square floor-to-ceiling pillar (synthetic boxes are <= 1.6 m tall, the
#   hall's columns round) and a whiteboard on a wall. All stand beside the
#   flight line, never on it: the pillar's near face 1.2 m from it, the table
#   1.5 m, the whiteboard 1.5 m, the rest ~2.5 m. The whiteboard (a bright
#   plain rectangle) is at the crop's left edge after the turn at gate_b.
# Not held out: the gate, the camera model, the mission.
description: unseen seminar room, low ceiling, gates on a line 30 deg off the room axis
seed: 11
room:
  size_m: [7.5, 5.5, 2.5]
  origin_m: [-0.6, 0.0]          # the room spans x -4.35..3.15, y -2.75..2.75
  floor: {color: [0.62, 0.38, 0.28], texture: tiles, texture_scale_m: 0.1}
  walls: {color: [0.72, 0.75, 0.66], texture: bricks, texture_scale_m: 0.2, contrast: 0.3}
  ceiling: {color: [0.92, 0.92, 0.9], texture: tiles, texture_scale_m: 0.6, contrast: 0.3}
light:
  direction: [0.05, -0.03, 1.0]  # towards the light: overhead panels, slightly towards +x
  ambient: 0.9
  diffuse: 0.25
  specular: 0.05
  distance: 2.2                  # inside the 2.5 m room (shadow-map light position)
gates:
  - name: gate_a
    position_m: [1.299, 0.75]    # 1.5 m from the start along 30 deg
    yaw_deg: 30                  # passed forwards along 30 deg
    opening_m: [0.8, 0.8]
    centre_height_m: 1.0
    bar_m: 0.05
    legs: true
    surface: {color: [1.0, 0.75, 0.1], texture: none}   # the lab's gate
  - name: gate_b
    position_m: [-2.165, -1.25]  # 4 m from gate_a along 210 deg
    yaw_deg: 210                 # passed forwards along 210 deg
    opening_m: [0.8, 0.8]
    centre_height_m: 1.0
    bar_m: 0.05
    legs: true
    surface: {color: [1.0, 0.75, 0.1], texture: none}
objects:
  - name: bookshelf
    shape: box
    position_m: [-1.8, 2.52, 0.9]    # against the +y wall
    size_m: [1.6, 0.45, 1.8]
    surface: {color: [0.4, 0.3, 0.22], texture: stripes, texture_scale_m: 0.04, contrast: 1.2}
  - name: whiteboard
    shape: box
    position_m: [0.8, 2.735, 1.45]   # on the +y wall
    size_m: [1.8, 0.03, 1.0]
    surface: {color: [0.95, 0.95, 0.95], texture: none}
  - name: lockers
    shape: box
    position_m: [-4.1, 1.2, 0.7]     # against the -x wall
    size_m: [0.5, 1.2, 1.4]
    surface: {color: [0.5, 0.58, 0.62], texture: stripes, texture_scale_m: 0.3, contrast: 0.5}
  - name: pillar
    shape: box
    position_m: [0.2, -1.6, 1.25]    # floor to ceiling, its near face 1.2 m beside the flight line
    size_m: [0.4, 0.4, 2.5]
    surface: {color: [0.6, 0.6, 0.58], texture: none}
  - name: table_top
    shape: box
    position_m: [1.3, -1.7, 0.74]
    size_m: [1.4, 0.7, 0.04]
    surface: {color: [0.82, 0.8, 0.74], texture: none}
  - {name: table_leg_1, shape: cylinder, position_m: [0.65, -1.4, 0.36], size_m: [0.025, 0.72], surface: {color: [0.2, 0.2, 0.22]}}
  - {name: table_leg_2, shape: cylinder, position_m: [1.95, -1.4, 0.36], size_m: [0.025, 0.72], surface: {color: [0.2, 0.2, 0.22]}}
  - {name: table_leg_3, shape: cylinder, position_m: [0.65, -2.0, 0.36], size_m: [0.025, 0.72], surface: {color: [0.2, 0.2, 0.22]}}
  - {name: table_leg_4, shape: cylinder, position_m: [1.95, -2.0, 0.36], size_m: [0.025, 0.72], surface: {color: [0.2, 0.2, 0.22]}}
