# gatenav default config: headless SITL, the two-gate lab world, the gate-to-gate mission.
# Every field has a default in gatenav/config.py; `gatenav config show` prints them all.
backend: sitl          # sitl (crazyflie and mavlink backends follow)
seed: 0

mission:
  kind: gates          # the paper's state machine: take off, IBVS to the gate, through, turn, repeat
  takeoff_height_m: 1.0
  gates:
    ibvs_done_px: 8.0          # paper
    traverse_distance_m: 1.4   # 0.3 m past the gate from the 1.1 m standoff (paper: 1.0 m from 0.5 m; docs/ibvs.md)
    turn_deg: 180.0            # paper

control:
  ibvs:
    gain: 0.5                  # lambda (paper)
    depth_mode: gate_size      # corner depths from the gate's size (paper: constant depth_m 0.5; docs/ibvs.md)
    min_corners: 3
    desired_distance_m: 1.1

sitl:
  world: two_gates     # a name in gatenav/sitl/worlds/ or a path
  gui: false
  start: {position_m: [0.0, 0.0], yaw_deg: 0.0}
  sensors:
    camera:
      enabled: true
      rate_hz: 30.0
      output: crop     # the network's 160x160 centre crop
  gap8:
    detector: cnn      # the shipped Frontnet (gatenav/perception/weights/frontnet.md); oracle: true corners + noise
    precision: int8    # as the GAP8 runs it (onnxruntime, QDQ per-tensor)
    inference_latency_s: 0.030
  uart:
    transport: pipe    # pipe | pty | socket (then `gatenav uart sniff <url>` can listen in)
  battery:
    hover_endurance_s: 240.0   # ~4 min, as the paper's Crazyflie
