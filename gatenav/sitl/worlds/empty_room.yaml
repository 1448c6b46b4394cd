# An empty 6 m x 6 m x 3 m room centred on the origin, for hover and
# optical-flow tests: a checkered floor (the Flow-deck needs texture),
# lightly textured walls, a plain ceiling. No gates, no objects.
description: empty 6 x 6 x 3 m room with a textured floor
seed: 0
room:
  size_m: [6.0, 6.0, 3.0]
  floor: {color: [0.6, 0.55, 0.5], texture: checker, texture_scale_m: 0.25}
  walls: {color: [0.85, 0.85, 0.82], texture: tiles, texture_scale_m: 0.5}
  ceiling: {color: [0.92, 0.92, 0.92], texture: none}
gates: []
objects: []
