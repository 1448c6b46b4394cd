# A lab-like room (9 m x 5 m x 3 m) with two gates on the x axis, 4 m apart,
# their fronts facing each other, as in the paper's two-gate circuit
# (take off to 1 m, servo on the gate until the IBVS error is < 8 px, fly
# 1.0 m forward and turn 180 deg, servo on the next gate).
#
# Gate convention (gatenav/sitl/world/layout.py): yaw_deg is the passage direction;
# a drone flying along it sees the gate's front.
#
#   x = -5 wall        gate_b (x=-2.5)    start (0,0)    gate_a (x=+1.5)      x = +4 wall
#        |                 <-|                 >              |->                |
#
# Intended circuit: the drone starts at (0, 0) facing +x (sitl.start
# defaults) with gate_a's front 1.5 m ahead. It passes gate_a along +x,
# flies on to 0.3 m past it (x ~ 1.8, mission.gates.traverse_distance_m),
# turns 180 deg and then sees gate_b's front ~4.3 m away, through gate_a's
# opening (gate_a's back is then close, outside the 160x160 crop's ~51 deg
# view). It flies back through gate_a (backwards) and on through gate_b
# along -x (forwards), on to x ~ -2.8, turns 180 deg and sees gate_a through
# gate_b: one loop is ~9 m, each gate is passed once each way.
#
# The distractors stand beside the flight line, never on it.
description: lab room with two facing gates 4 m apart and three distractor objects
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
    surface: {color: [1.0, 0.75, 0.1], texture: none}   # yellow-orange: bright in greyscale
  - name: gate_b
    position_m: [-2.5, 0.0]
    yaw_deg: 180                 # passed forwards along -x
    opening_m: [0.8, 0.8]
    centre_height_m: 1.0
    bar_m: 0.05
    legs: true
    surface: {color: [1.0, 0.75, 0.1], texture: none}   # yellow-orange: bright in greyscale
objects:
  - name: cabinet
    shape: box
    position_m: [-0.5, 2.0, 0.45]   # against the +y wall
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
