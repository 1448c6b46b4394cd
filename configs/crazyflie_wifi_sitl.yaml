# The gate mission over cflib with the AI-deck's detections over its Wi-Fi (CPX over TCP), against the SITL:
# the untethered path. The GAP8 runs the shipped CNN on rendered frames and sends its detections to the host.
#
#   terminal 1 (the vehicle):  python -m gatenav.sitl.serve --config configs/crazyflie_wifi_sitl.yaml --report sitl.json
#   terminal 2 (the flight):   gatenav fly -c configs/crazyflie_wifi_sitl.yaml
#
# configs/crazyflie_sitl.yaml is the same flight with the detections on a UART wire and the oracle detector.
# On a real Crazyflie 2.1 + AI-deck (Wi-Fi as an access point) + Flow-deck only the crazyflie: section changes:
#   crazyflie:
#     uri: radio://0/80/2M/E7E7E7E7E7      # Crazyradio PA
#     aideck: wifi
#     aideck_wifi_address: 192.168.4.1:5000  # the deck's own access point (its address on your network in STA mode)
# Host-side inference instead (the GAP8 streams its camera, as the AI-deck examples' wifi-img-streamer):
#   crazyflie: {aideck_wifi_mode: stream}   and   sitl: {aideck_wifi: {send_detections: false, stream_images: true}}
backend: crazyflie
seed: 0

crazyflie:
  uri: udp://127.0.0.1:19850            # the SITL's CRTP server (sitl.crtp below)
  aideck: wifi                          # the detections over CPX/TCP, not the UART
  aideck_wifi_address: 127.0.0.1:5000   # the SITL's AI-deck (sitl.aideck_wifi below); real deck in AP mode: 192.168.4.1:5000
  aideck_wifi_mode: detections          # the GAP8's detections; stream: frames to this side, detector run here
  aideck_wifi_detector: cnn             # stream mode only: the network run on this side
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
      output: crop                      # 160x160 greyscale: the network's input, and the streamed image
      render: true                      # the CNN looks at pixels
  gap8:
    detector: cnn                       # the shipped Frontnet, int8, as the GAP8 runs it
    precision: int8
  uart:
    transport: pipe                     # the GAP8's UART to the STM32 stays inside the SITL; the host uses Wi-Fi
  crtp:
    enabled: true
    host: 127.0.0.1
    port: 19850
  aideck_wifi:
    enabled: true                       # the ESP32's CPX server: one client, as on the deck
    host: 127.0.0.1
    port: 5000                          # the deck's port (aideck-esp-firmware main/wifi.c)
    send_detections: true
    stream_images: false
