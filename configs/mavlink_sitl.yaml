# The gate mission over pymavlink, against the SITL's MAVLink endpoint -- the same mission as configs/sitl.yaml.
#
#   terminal 1 (the vehicle):  python -m gatenav.sitl.serve --config configs/mavlink_sitl.yaml --report sitl.json
#   terminal 2 (the flight):   gatenav fly -c configs/mavlink_sitl.yaml
#   (optional) a ground station: QGroundControl gets telemetry on 127.0.0.1:14550 (sitl.mavlink.outputs)
#
# The serve process reads the sitl: section; the flight process reads backend:, mavlink:, mission:, control:.
# For a real MAVLink vehicle only the mavlink: section changes, e.g.
#   mavlink:
#     connection: udpin:0.0.0.0:14540     # PX4 offboard API port; ArduPilot SITL: tcp:127.0.0.1:5760
#     connection: /dev/ttyACM0            # a telemetry radio or USB (with baud: 57600 / 115200)
#     signing_key_file: ~/.gatenav/mavlink.key
#     aideck_uart_url: /dev/ttyUSB0       # or: tunnel (detections forwarded in TUNNEL messages)
backend: mavlink
seed: 0

mavlink:
  connection: udpout:127.0.0.1:14560    # the SITL's MAVLink endpoint (sitl.mavlink below)
  frame: body_ned                       # SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED, type mask 0x05C7
  heartbeat_timeout_s: 1.5              # no vehicle heartbeat for this long: link_lost, estimate invalid -> land
  auto_arm: true
  aideck_uart_url: socket://127.0.0.1:19861   # the simulated GAP8's UART (sitl.uart below); or: tunnel
  # signing_key_file: configs/mavlink_signing.key   # with sitl.mavlink.signing_key_file: the same key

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
  realtime: true
  start: {position_m: [0.0, 0.0], yaw_deg: 0.0}
  sensors:
    camera:
      enabled: true
      rate_hz: 30.0
      output: crop
      render: false
  gap8:
    detector: oracle
  uart:
    transport: socket
    host: 127.0.0.1
    port: 19861
  mavlink:
    enabled: true
    host: 127.0.0.1
    port: 14560
    outputs: []                         # e.g. ["127.0.0.1:14550"] for QGroundControl
    telemetry_rate_hz: 50.0
    # Link loss, as PX4 (also PARAM_SET-able under PX4's names). The flight side above heartbeats at
    # mavlink.heartbeat_rate_hz 1 Hz (so do MAVProxy and QGroundControl): far inside datalink_timeout_s.
    offboard_timeout_s: 1.0             # COM_OF_LOSS_T: OFFBOARD with no setpoint this long ->
    offboard_loss_action: hold          #   COM_OBL_RC_ACT: hold | land | return | disarm
    datalink_timeout_s: 10.0            # COM_DL_LOSS_T: nothing at all from a ground station this long ->
    datalink_loss_action: land          #   NAV_DLL_ACT: none | hold | land | return | disarm
    # origin_lat_deg: 47.397742         # GLOBAL_POSITION_INT / HOME_POSITION of the world origin
    # origin_lon_deg: 8.545594
    # origin_alt_m: 488.0
    # signing_key_file: configs/mavlink_signing.key
    # tlog: runs/sitl.tlog              # MAVProxy / QGroundControl replay it
