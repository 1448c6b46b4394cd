# The scripted flight (the SITL-vehicle check): take off, forward through gate_a, sideways, up, a yaw
# turn, land. `gatenav fly -c configs/scripted.yaml`
# Every field has a default in gatenav/config.py; `gatenav config show` prints them all.
backend: sitl          # sitl (crazyflie and mavlink backends follow)
seed: 0

mission:
  kind: scripted
  takeoff_height_m: 1.0
  # forward, sideways, up, a yaw turn, with hovers between (body-frame velocities)
  script:
    - {name: hover,    duration_s: 3.0}
    - {name: forward,  duration_s: 4.0, vx: 0.5}   # 2 m: through gate_a of the two_gates world
    - {name: hover,    duration_s: 1.5}
    - {name: sideways, duration_s: 2.0, vy: 0.5}
    - {name: hover,    duration_s: 1.5}
    - {name: up,       duration_s: 2.0, climb_m: 0.3}
    - {name: yaw,      duration_s: 1.0, yaw_rate_dps: 90.0}
    - {name: hover,    duration_s: 2.0}

sitl:
  world: two_gates     # a name in gatenav/sitl/worlds/ or a path
  gui: false
  start: {position_m: [0.0, 0.0], yaw_deg: 0.0}
  sensors:
    camera:
      enabled: true
      rate_hz: 30.0
      output: crop     # the network's 160x160 centre crop
