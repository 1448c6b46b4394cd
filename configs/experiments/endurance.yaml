# The paper's Table III in the SITL: full-battery gate-to-gate missions (the default config: two_gates,
# ~4 min of hover endurance), per detector, 5 seeds (as benchmarks/bench_mission.py endurance).
# Paper, real flights: CNN 13 gates on average, 15 best, 87 m average, 97 m best; 4 of 5 missions.
name: endurance
description: Table III -- full-battery missions in two_gates, gates per mission, distance, peak speed, success.
config: configs/sitl.yaml
axes:
  world: [two_gates]
  # oracle: true corners + 1 px noise, projected at each frame's capture pose: it never reads the pixels, so
  # its camera does not render (the same frames, capture times and flight, bit for bit; ~2x less wall time)
  detector: [cnn, fcnn, {name: oracle, set: {sitl.sensors.camera.render: false}}]
  seeds: [0, 1, 2, 3, 4]
metrics:
  - {field: gates_passed, stat: mean, label: gates per mission}
  - {field: gates_passed, stat: max, label: best gates}
  - {field: distance_m, stat: mean, label: "distance [m]"}
  - {field: peak_speed_mps, stat: mean, label: "peak speed [m/s]"}
  - {field: mission_success, stat: rate, label: success rate}
  - {field: collisions, stat: mean}
