"""What the SITL's MAVLink endpoint sends: its streams, one-off replies and the GAP8's detections.

A mixin of :class:`~.endpoint.MavlinkEndpoint` (it uses the endpoint's ``vehicle``, ``cfg``, ``mav``,
``streams`` and mode state). Frames are MAVLink's NED/FRD: world x north = our x, east = -y, down = -z;
body forward-right-down; yaw clockwise from north = -our yaw.
"""

from __future__ import annotations

import math
import zlib

from pymavlink.dialects.v20 import common as mavlink2

from gatenav.hal.aideck.gate_protocol import GateDetection

from . import modes as px4

M = mavlink2
GATE_TUNNEL_PAYLOAD_TYPE = 0x8C50  # > 32767: a private payload type (MAVLink TUNNEL spec)
EARTH_R = 6378137.0  # WGS-84 equatorial radius (m): local metres -> degrees near the origin
# what the vehicle has (SYS_STATUS): gyro, accelerometer, the Flow deck's flow and ToF, attitude/position
# estimate, motors -- no GPS, magnetometer, barometer, RC or geofence (so no fence can be "breached")
_SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW
            | M.MAV_SYS_STATUS_SENSOR_LASER_POSITION | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
# AUTOPILOT_VERSION.capabilities: only what this endpoint answers (PX4 mavlink_main.cpp sets these and more)
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT)


class TelemetryMixin:
    """The endpoint's outgoing side."""

    def _telemetry(self) -> None:
        t = self.vehicle.t
        if not self.peers and not self.outputs:
            return
        self._param_out()
        for s in self.streams.values():
            if s[1] is not None and t + 1e-9 >= s[2]:
                s[2] = max(s[2] + s[1], t)  # keep the rate (no drift) but never burst to catch up
                s[3]()
        self._gate_out(t)

    def _ms(self) -> int:
        return int(self.vehicle.t * 1000) & 0xFFFFFFFF

    def _send_heartbeat(self) -> None:
        mode = px4.MODES[self.mode]
        base = mode.base_flags | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        status = M.MAV_STATE_CRITICAL if self.failsafe and self.armed else (
            M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY)
        self.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, mode.custom_mode, status)

    def _send_attitude(self) -> None:
        roll, pitch, yaw = self.vehicle.estimate().attitude
        p, q, r = self.vehicle.estimator.rates()
        self.mav.attitude_send(self._ms(), roll, -pitch, -yaw, p, -q, -r)

    def _send_local_position(self) -> None:
        e = self.vehicle.estimate()
        if all(math.isfinite(v) for v in (*e.position, *e.velocity)):
            x, y, z = e.position
            vx, vy, vz = e.velocity
            self.mav.local_position_ned_send(self._ms(), x, -y, -z, vx, -vy, -vz)

    def _send_distance(self) -> None:
        veh = self.vehicle
        rng = veh.last_range
        if rng is not None:
            max_cm = int(veh.tof_max_range_m * 100)
            cm = int(round(rng.range_m * 100)) if rng.valid and math.isfinite(rng.range_m) else max_cm + 1
            self.mav.distance_sensor_send(self._ms(), 1, max_cm, max(0, min(65535, cm)),
                                          M.MAV_DISTANCE_SENSOR_LASER, 0, M.MAV_SENSOR_ROTATION_PITCH_270, 255)

    def _send_flow(self) -> None:
        veh = self.vehicle
        fl, rng = veh.last_flow, veh.last_range
        if fl is not None:
            k = veh.flow_rad_per_count
            dist = rng.range_m if rng is not None and rng.valid else -1.0
            self.mav.optical_flow_rad_send(int(fl.timestamp * 1e6), 0, int(fl.dt * 1e6), fl.dpixel_x * k,
                                           fl.dpixel_y * k, 0.0, 0.0, 0.0, 0, int(fl.squal) if fl.valid else 0, 0,
                                           float(dist) if math.isfinite(dist) else -1.0)

    def _battery(self) -> tuple[float, int]:
        bs = self.vehicle.battery()
        return (4.2, 100) if bs is None else (bs.voltage, int(round(100 * bs.remaining)))

    def _send_sys_status(self) -> None:
        volt, rem = self._battery()
        enabled = _SENSORS if self.armed else _SENSORS & ~M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        # health: the geofence bit set too -- there is no fence, so nothing is breached (MAVProxy's fence module
        # starts "healthy" and says "fence breach" when the health bit is clear, mavproxy_fence.handle_sys_status)
        health = _SENSORS | M.MAV_SYS_STATUS_GEOFENCE
        if not self.vehicle.estimate().valid:
            health &= ~M.MAV_SYS_STATUS_AHRS
        self.mav.sys_status_send(_SENSORS, enabled, health, 0, int(volt * 1000), -1, rem, 0, 0, 0, 0, 0, 0)

    def _send_battery(self) -> None:
        volt, rem = self._battery()
        cells = [int(volt * 1000)] + [65535] * 9
        self.mav.battery_status_send(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, cells, -1, -1, -1,
                                     rem)

    def _landed_state(self) -> int:
        if not self.armed or not self._flying():
            return M.MAV_LANDED_STATE_TAKEOFF if self.mode == "takeoff" and self.armed else M.MAV_LANDED_STATE_ON_GROUND
        return {"takeoff": M.MAV_LANDED_STATE_TAKEOFF, "land": M.MAV_LANDED_STATE_LANDING}.get(
            self.mode, M.MAV_LANDED_STATE_IN_AIR)

    def _send_extended_state(self) -> None:
        self.mav.extended_sys_state_send(M.MAV_VTOL_STATE_UNDEFINED, self._landed_state())

    def _geodetic(self, x: float, y: float, z: float) -> tuple[int, int, int]:
        """lat, lon (degE7) and altitude AMSL (mm) of a point in our world, from the configured origin."""
        cfg = self.cfg
        lat = cfg.origin_lat_deg + math.degrees(x / EARTH_R)
        lon = cfg.origin_lon_deg + math.degrees(-y / (EARTH_R * math.cos(math.radians(cfg.origin_lat_deg))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((cfg.origin_alt_m + z - self._ground_z) * 1000))

    def _send_global_position(self) -> None:
        e = self.vehicle.estimate()
        if not all(math.isfinite(v) for v in (*e.position, *e.velocity)):
            return
        x, y, z = e.position
        lat, lon, alt = self._geodetic(x, y, z)
        vx, vy, vz = e.velocity
        hdg = int(round(math.degrees(-e.attitude[2]) * 100)) % 36000
        cm = lambda v: max(-32768, min(32767, int(round(v * 100))))  # noqa: E731
        self.mav.global_position_int_send(self._ms(), lat, lon, alt, int(round((z - self._ground_z) * 1000)),
                                          cm(vx), cm(-vy), cm(-vz), hdg)

    def _send_home(self) -> None:
        sp0 = self.vehicle.start_pose
        lat, lon, alt = self._geodetic(sp0.x, sp0.y, sp0.z)
        yaw = -sp0.yaw  # NED heading of the start; the quaternion is w, x, y, z
        q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        self.mav.home_position_send(lat, lon, alt, sp0.x, -sp0.y, -sp0.z, q, 0.0, 0.0, 0.0,
                                    int(self.vehicle.t * 1e6))

    def _send_version(self) -> None:
        uid = zlib.crc32(f"gatenav-sitl-{self.cfg.system_id}".encode())
        self.mav.autopilot_version_send(CAPABILITIES, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid)

    def _gate_out(self, t: float) -> None:
        if not self._gate_bytes:
            return
        data = bytes(self._gate_bytes)
        self._gate_bytes.clear()
        for k in range(0, len(data), 128):
            chunk = data[k:k + 128]
            self.mav.tunnel_send(0, 0, GATE_TUNNEL_PAYLOAD_TYPE, len(chunk), list(chunk) + [0] * (128 - len(chunk)))
            self.counts["tunnel"] += 1
        for msg in self._gate_decoder.feed(data):
            if isinstance(msg, GateDetection) and any(msg.visible):
                self._landing_target(t, msg)

    def _landing_target(self, t: float, d: GateDetection) -> None:
        pts = [(u, v) for (u, v), vis in zip(d.corners_px, d.visible) if vis]
        us, vs = [p[0] for p in pts], [p[1] for p in pts]
        u, v = sum(us) / len(us), sum(vs) / len(vs)
        f = self._f
        size_x = 2 * math.atan((max(us) - min(us)) / (2 * f)) if len(pts) > 1 else 0.0
        size_y = 2 * math.atan((max(vs) - min(vs)) / (2 * f)) if len(pts) > 1 else 0.0
        dist = self._gate_w / (2 * math.tan(size_x / 2)) if size_x > 1e-3 and len(pts) == 4 else 0.0
        angle_x, angle_y = self._camera.pixel_angles(u, v)
        self.mav.landing_target_send(int(t * 1e6), 0, M.MAV_FRAME_BODY_FRD, angle_x, angle_y, dist, size_x, size_y)
        self.counts["landing_targets"] += 1

