# The gate mission over cflib, against the SITL's CRTP server -- the same mission as configs/sitl.yaml.
#
#   terminal 1 (the vehicle):  python -m gatenav.sitl.serve --config configs/crazyflie_sitl.yaml --report sitl.json
#   terminal 2 (the flight):   gatenav fly -c configs/crazyflie_sitl.yaml
#
# The serve process reads the sitl: section (it ignores backend:); the flight process reads backend:,
# crazyflie: and mission:/control:. On a real Crazyflie 2.1 + AI-deck + Flow-deck only the crazyflie:
# section changes, e.g.
#   crazyflie:
#     uri: radio://0/80/2M/E7E7E7E7E7      # Crazyradio PA; usb://0 over USB
#     aideck_uart_url: /dev/ttyUSB0        # a USB-UART adapter on the GAP8's UART (IDSIA links: 115200 baud)
#     aideck_uart_baud: 115200
# Untethered, the detections come over the AI-deck's Wi-Fi instead (aideck: wifi): configs/crazyflie_wifi_sitl.yaml.
backend: crazyflie
seed: 0

crazyflie:
  uri: udp://127.0.0.1:19850            # the SITL's CRTP server (sitl.crtp below)
  aideck_uart_url: socket://127.0.0.1:19860   # the simulated GAP8's UART (sitl.uart below)
  log_period_ms: 10
  link_timeout_s: 0.5                   # no log data for this long: link_lost, estimate invalid -> land
  reset_estimator: true

mission:
  kind: gates
  takeoff_height_m: 1.0
  gates:
    ibvs_done_px: 8.0
    traverse_distance_m: 1.6
    turn_deg: 180.0

control:
  ibvs:
    gain: 0.5
    depth_mode: gate_size
    min_corners: 3
    desired_distance_m: 1.1

sitl:
  world: two_gates
  realtime: true                        # a hardware backend flies on the wall clock
  start: {position_m: [0.0, 0.0], yaw_deg: 0.0}
  sensors:
    camera:
      enabled: true
      rate_hz: 30.0
      output: crop
      render: false                     # the oracle detector does not look at pixels
  gap8:
    detector: oracle
  uart:
    transport: socket                   # the GAP8's detections on TCP, read through pyserial socket://
    host: 127.0.0.1
    port: 19860
  crtp:
    enabled: true
    host: 127.0.0.1
    port: 19850
