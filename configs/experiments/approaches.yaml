# The paper's Table IV in the SITL: start 2.0 m from gate_a at -45, 0 and +45 deg off its axis, facing it,
# 25 s of mission, 5 seeds (100..104), as benchmarks/bench_mission.py approaches. A run succeeds when it
# passes gate_a front to back with no collision (approach_success). Paper, CNN: 5/5, 5/5, 4/5.
name: approaches
description: Table IV -- approaches from -45/0/+45 deg at 2.0 m, success and time to the first gate.
config: configs/sitl.yaml
fixed:
  mission.gates.duration_s: 25.0
axes:
  detector: [cnn, fcnn]
  start:
    - {label: "-45deg", gate: gate_a, distance_m: 2.0, angle_deg: -45}
    - {label: "0deg", gate: gate_a, distance_m: 2.0, angle_deg: 0}
    - {label: "+45deg", gate: gate_a, distance_m: 2.0, angle_deg: 45}
  seeds: {first: 100, count: 5}
metrics:
  - {field: approach_success, stat: rate, label: success rate}
  - {field: first_gate_s, stat: mean, label: "time to first gate [s]"}
  - {field: collisions, stat: mean}
