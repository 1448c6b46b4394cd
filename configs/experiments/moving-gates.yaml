# The paper's moving-gate test in the SITL: a 5-minute flight while the gates are carried about
# (paper, real flight: 13 passes in 5 min, no crash). World moving_gates: the lab room with gate_a on
# a random walk drawn from each flight's seed and gate_b on a looping path (gatenav/sitl/world/motion.py;
# the world file says how far and how fast). Seeds 0..4: five different walks of gate_a.
# The oracle (no pixels) beside the CNN separates what perception costs from what control does.
name: moving-gates
description: the paper's moving gates -- 5-minute missions while both gates are carried about, passes and collisions.
config: configs/sitl.yaml
fixed:
  sitl.world: moving_gates
  mission.gates.duration_s: 300.0
axes:
  detector:
    - cnn
    - {name: oracle, set: {sitl.sensors.camera.render: false}}   # true corners + 1 px noise; no pixels to draw
  seeds: [0, 1, 2, 3, 4]
metrics:
  - {field: gates_passed, stat: mean, label: passes per mission}
  - {field: gates_passed, stat: min, label: fewest passes}
  - {field: collisions, stat: mean}
  - {field: mission_success, stat: rate, label: success rate}
  - {field: distance_m, stat: mean, label: "distance [m]"}
