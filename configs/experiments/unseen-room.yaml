# The paper's unseen-room flight in the SITL: the shipped CNN flies
# the gate-to-gate mission for 4 min in unseen_room, a world no dataset domain draws from (its
# size, textures, light and distractors are held out; its gates stand on a line 30 deg off the
# room's axis: gatenav/sitl/worlds/unseen_room.yaml), 5 seeds. Paper, real flight: 7 gate passes
# in 4 min, no crash.
name: unseen-room
description: the paper's unseen room -- 4 min missions in unseen_room, gates passed, collisions, success, distance.
config: configs/sitl.yaml
fixed:
  mission.gates.duration_s: 240.0   # 4 min, as the paper's unseen-room flight
  sitl.start.position_m: [0.0, 0.0]
  sitl.start.yaw_deg: 30.0          # facing gate_a, 1.5 m ahead (as two_gates' start)
axes:
  world: [unseen_room]
  detector: [cnn]           # the oracle for reference: gatenav experiment unseen-room --set sitl.gap8.detector=oracle
  seeds: [0, 1, 2, 3, 4]
metrics:
  - {field: gates_passed, stat: mean, label: gates per mission}
  - {field: gates_passed, stat: max, label: best gates}
  - {field: collisions, stat: mean}
  - {field: mission_success, stat: rate, label: success rate}
  - {field: distance_m, stat: mean, label: "distance [m]"}
