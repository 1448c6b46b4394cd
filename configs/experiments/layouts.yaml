# The mission away from the straight two-gate circuit (issue 12): the two shipped non-straight layouts,
# offset_gates (gate_b 0.9 m off gate_a's axis and yawed 18 deg: after each turn the next gate is near the
# image edge or outside it) and gate_track (four gates in a zigzag, 4 m legs at 19 deg), per detector,
# 5 seeds. 150 s of mission, ~11 s a gate (approach, pass, turn): offset_gates laps a, b ~6 times;
# gate_track flies a, b, c, d, then (gate_d's turn leaves no gate in view) searches, finds gate_c
# and goes on c, d, c, d (the header comments of gatenav/sitl/worlds/<name>.yaml); in the SITL,
# seed 0: 13 and 12 forward passages, for either detector. forward_passages counts the judge's
# front-to-back passages only; gates_passed counts both ways (the drone flies back out through the gate
# it has just passed on its way to the next).
name: layouts
description: offset_gates and gate_track -- gates passed, collisions, success, forward passages in 150 s.
config: configs/sitl.yaml
fixed:
  mission.gates.duration_s: 150.0
axes:
  world: [offset_gates, gate_track]
  # the oracle projects the true corners at the capture pose, never reading the pixels: no rendering
  detector: [cnn, {name: oracle, set: {sitl.sensors.camera.render: false}}]
  seeds: [0, 1, 2, 3, 4]
metrics:
  - {field: gates_passed, stat: mean, label: gates passed}
  - {field: forward_passages, stat: mean, label: forward passages}
  - {field: collisions, stat: mean}
  - {field: mission_success, stat: rate, label: success rate}
