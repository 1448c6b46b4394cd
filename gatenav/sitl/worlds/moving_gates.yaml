# The lab room of two_gates with both gates carried about during the flight, as the paper's
# moving-gate test (the gates "continuously moved (including vertically), even when the drone is
# approaching them", by hand, during a 5-minute flight: 13 passes, 108 m, no crash).
#
#   x = -5 wall        gate_b (x=-2.5)    start (0,0)    gate_a (x=+1.5)      x = +4 wall
#                      path: slides to           random walk: +-0.3 m along x,
#                      y -0.4 and +0.4 and       +-0.5 m across, +-20 deg, lifted up to
#                      back, turning +-15 deg,   0.25 m, a new pose every 2-6 s, from t = 8 s
#                      lifted 0.2 m and lowered
#
# Both gates move like a carried gate (gatenav/sitl/world/motion.py): from pose to pose, stopping
# at each, at most 0.3 m/s and 20 deg/s, also while the drone approaches, and held still only while
# the drone is within 1.0 m of the gate's centre (nobody pulls a gate away from a drone flying
# through it; the mission's blind traverse starts ~1.1 m in front of the gate). A gate on legs is
# lifted, never sunk into the floor. gate_a's walk is drawn from each flight's seed
# (seed: null), so seeds differ in where gate_a goes; gate_b's path is the same in every flight.
# The bounds keep both frames 0.4 m or more from the distractors and the walls.
description: two_gates with gate_a on a random walk and gate_b on a looping path (the paper's moving gates)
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
    motion:
      kind: random_walk
      along_m: 0.3
      across_m: 0.5
      yaw_deg: 20
      up_m: 0.25                 # lifted off its feet by up to 0.25 m
      max_speed_mps: 0.3         # a person walking a gate across a room, slowly
      max_yaw_rate_dps: 20
      hold_s: [2.0, 6.0]
      start_s: 8.0               # still through the take-off and the first approach's start
      seed: null                 # each flight's seed draws its own walk
      hold_within_m: 1.0
  - name: gate_b
    position_m: [-2.5, 0.0]
    yaw_deg: 180                 # passed forwards along -x
    opening_m: [0.8, 0.8]
    centre_height_m: 1.0
    bar_m: 0.05
    legs: true
    surface: {color: [1.0, 0.75, 0.1], texture: none}
    motion:
      kind: path
      loop: true                 # 60 s a lap: out to one side, to the other, back
      max_speed_mps: 0.3
      max_yaw_rate_dps: 20
      hold_within_m: 1.0
      waypoints:
        - {t_s: 10, position_m: [-2.5, 0.0], yaw_deg: 180}      # still for 10 s
        - {t_s: 14, position_m: [-2.5, -0.4], yaw_deg: 195}
        - {t_s: 20, position_m: [-2.5, -0.4], yaw_deg: 195}     # held there
        - {t_s: 24, position_m: [-2.5, -0.4], yaw_deg: 195, height_m: 1.2}   # lifted
        - {t_s: 30, position_m: [-2.5, -0.4], yaw_deg: 195, height_m: 1.2}
        - {t_s: 37, position_m: [-2.3, 0.4], yaw_deg: 165}      # and set down on the other side
        - {t_s: 52, position_m: [-2.3, 0.4], yaw_deg: 165}
        - {t_s: 60, position_m: [-2.5, 0.0], yaw_deg: 180}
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
