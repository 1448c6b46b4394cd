# A four-gate zigzag track (issue 12) for the mission's manoeuvre: pass a
# gate, fly on 0.3 m, turn 180 deg (plus the gate's measured yaw) and find the
# next one. Two columns of gates 4 m apart (x = +1.5 and x = -2.5), each row
# 1.4 m further along +y; each gate's axis points back along the next leg, so
# after its turn the drone faces the next gate, and arrives at it ~39 deg off
# that gate's axis (the IBVS slides it onto the axis at the standoff). The
# gate before, 2 x 19.3 deg to the other side, stays outside the ~51 deg crop.
#
#    y = 4.2   gate_d (-2.5)  <-
#    y = 2.8                          -> gate_c (+1.5)
#    y = 1.4   gate_b (-2.5)  <-
#    y = 0.0        start (0, 0) >    -> gate_a (+1.5)
#
# Start: the sitl.start defaults, (0, 0) facing +x, gate_a 1.5 m ahead and
# turned 19 deg. Order: a, b, c, d; after gate_d the drone faces +x/+y with
# no gate in view and searches (gate_c's back is the nearest one it finds).
description: four gates in a zigzag, 4 m legs at 19 deg, each gate facing the next leg
seed: 2
room:
  size_m: [9.0, 6.8, 3.0]
  origin_m: [-0.5, 2.1]          # the room spans x -5..4, y -1.3..5.5
  floor: {color: [0.55, 0.5, 0.45], texture: noise, texture_scale_m: 0.08}
  walls: {color: [0.66, 0.67, 0.7], texture: noise, texture_scale_m: 0.3}
  ceiling: {color: [0.93, 0.93, 0.93], texture: none}
gates:
  - name: gate_a
    position_m: [1.5, 0.0]
    yaw_deg: -19.3               # axis along the leg to gate_b (reversed)
    opening_m: [0.8, 0.8]
    centre_height_m: 1.0
    bar_m: 0.05
    legs: true
    surface: {color: [1.0, 0.75, 0.1], texture: none}
  - name: gate_b
    position_m: [-2.5, 1.4]
    yaw_deg: 199.3
    opening_m: [0.8, 0.8]
    centre_height_m: 1.0
    bar_m: 0.05
    legs: true
    surface: {color: [1.0, 0.75, 0.1], texture: none}
  - name: gate_c
    position_m: [1.5, 2.8]
    yaw_deg: -19.3
    opening_m: [0.8, 0.8]
    centre_height_m: 1.0
    bar_m: 0.05
    legs: true
    surface: {color: [1.0, 0.75, 0.1], texture: none}
  - name: gate_d
    position_m: [-2.5, 4.2]
    yaw_deg: 199.3
    opening_m: [0.8, 0.8]
    centre_height_m: 1.0
    bar_m: 0.05
    legs: true
    surface: {color: [1.0, 0.75, 0.1], texture: none}
objects:
  - name: cabinet
    shape: box
    position_m: [3.3, 4.6, 0.45]    # in the +x/+y corner, beyond gate_c
    size_m: [0.8, 0.5, 0.9]
    surface: {color: [0.3, 0.35, 0.45], texture: none}
  - name: crate
    shape: box
    position_m: [3.2, -0.8, 0.25]
    size_m: [0.5, 0.5, 0.5]
    yaw_deg: 20
    surface: {color: [0.7, 0.55, 0.35], texture: stripes, texture_scale_m: 0.05}
  - name: bin
    shape: cylinder
    position_m: [-4.4, 2.8, 0.35]
    size_m: [0.2, 0.7]             # radius, height
    surface: {color: [0.2, 0.2, 0.2], texture: none}
