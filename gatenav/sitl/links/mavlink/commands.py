"""What the SITL's MAVLink endpoint does with what it is told: commands, modes, parameters, missions and
position targets.

A mixin of :class:`~.endpoint.MavlinkEndpoint`. Commands come the same from COMMAND_LONG and
COMMAND_INT; modes are PX4's (:mod:`.modes`); parameter values go through :mod:`.params`.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from gatenav.hal.types import StopSetpoint, VelocityWorldSetpoint
from gatenav.sitl.firmware.commander import ABS, VELOCITY, ControlSetpoint

from . import modes as px4
from .params import decode_value

M = mavlink2
FORCE_DISARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 (MAVLink common)
DISARM_STOP_S = 3.0  # > the supervisor's 2 s landed timeout (supervisor.c)
PARAMS_PER_POLL = 10  # PARAM_VALUEs sent per poll while a list is going out
# SET_POSITION_TARGET type mask bits (MAVLink POSITION_TARGET_TYPEMASK)
_X, _Y, _Z, _VX, _VY, _VZ, _ACC, _FORCE, _YAW, _YAW_RATE = 1, 2, 4, 8, 16, 32, 0x1C0, 0x200, 0x400, 0x800
_BODY_FRAMES = (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD)
_LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_FRD, M.MAV_FRAME_LOCAL_OFFSET_NED)


class CommandsMixin:
    """The endpoint's incoming side, past the parser."""

    # ------------------------------------------------------------------ parameters and missions
    def _param_list(self, _m) -> None:
        # queued and sent PARAMS_PER_POLL at a time (PX4 paces its list too): a request repeated while the list
        # is going out restarts it instead of multiplying it, so a flood of requests cannot become one of replies
        self._param_queue = list(range(len(self.params.all())))

    def _param_out(self) -> None:
        if not self._param_queue:
            return
        ps = self.params.all()
        batch, self._param_queue = self._param_queue[:PARAMS_PER_POLL], self._param_queue[PARAMS_PER_POLL:]
        for i in batch:
            if i < len(ps):
                self._param_value(i, ps[i], len(ps))

    def _param_read(self, m) -> None:
        ps = self.params.all()
        name = m.param_id if isinstance(m.param_id, str) else bytes(m.param_id).decode(errors="replace")
        name = name.rstrip("\0")
        if m.param_index >= 0:
            if m.param_index < len(ps):
                self._param_value(m.param_index, ps[m.param_index], len(ps))
            return
        hit = self.params.find(name)
        if hit is not None:
            self._param_value(hit[0], hit[1], len(ps))

    def _param_set(self, m) -> None:
        name = m.param_id if isinstance(m.param_id, str) else bytes(m.param_id).decode(errors="replace")
        name = name.rstrip("\0")
        hit = self.params.find(name)
        if hit is None:
            self.counts["param_refused"] += 1
            self._text(f"unknown parameter {name}"[:50], M.MAV_SEVERITY_WARNING)
            return
        index, p = hit
        why = self.params.set(p, decode_value(m.param_value, m.param_type, p.mav_type))
        if why is None:
            self.counts["param_sets"] += 1
        else:
            self.counts["param_refused"] += 1
            self._text(why, M.MAV_SEVERITY_WARNING)
        self._param_value(index, p, len(self.params.all()))  # the value held now, changed or not

    def _mission_upload(self, m) -> None:
        # the SITL flies no stored missions: an upload is refused at once (MAVLink mission protocol: MISSION_ACK
        # with an error ends the transaction); an empty one is trivially accepted
        result = M.MAV_MISSION_ACCEPTED if m.count == 0 else M.MAV_MISSION_UNSUPPORTED
        self.mav.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(), result, m.mission_type)

    # ------------------------------------------------------------------ commands and modes
    def _command(self, cmd: int, p: tuple, frame: int | None) -> None:
        self.counts["commands"] += 1
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                if not self.armed:
                    if not self.vehicle.estimate().valid:  # PX4's preflight check: no arming on a bad estimate
                        self._warn_once("arm", "arming denied: estimate not ready")
                        return self._ack(cmd, M.MAV_RESULT_TEMPORARILY_REJECTED)
                    if self.mode == "offboard" and self.vehicle.t - self._last_sp_t > self.of_loss_t:
                        return self._ack(cmd, M.MAV_RESULT_DENIED)  # PX4: offboard needs a setpoint stream
                    self.armed, self.failsafe = True, None
                    self._text("armed")
                return self._ack(cmd, M.MAV_RESULT_ACCEPTED)
            if self._flying() and int(p[1]) != FORCE_DISARM:
                return self._ack(cmd, M.MAV_RESULT_DENIED)  # in the air: only a forced disarm
            self._disarm("disarm command")
            return self._ack(cmd, M.MAV_RESULT_ACCEPTED)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = p[6] if math.isfinite(p[6]) and p[6] > 0 else self.takeoff_alt
            return self._ack(cmd, M.MAV_RESULT_ACCEPTED if self._takeoff(float(alt)) else M.MAV_RESULT_DENIED)
        if cmd == M.MAV_CMD_NAV_LAND:
            return self._ack(cmd, M.MAV_RESULT_ACCEPTED if self._switch("land") else M.MAV_RESULT_DENIED)
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._ack(cmd, M.MAV_RESULT_ACCEPTED if self._switch("rtl") else M.MAV_RESULT_DENIED)
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return self._ack(cmd, M.MAV_RESULT_DENIED)  # only PX4's custom modes exist here
            key = px4.mode_from_custom(int(p[1]), int(p[2]))
            return self._ack(cmd, M.MAV_RESULT_ACCEPTED if self._switch(key) else M.MAV_RESULT_DENIED)
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            fn = self.on_request.get(int(p[0]))
            self._ack(cmd, M.MAV_RESULT_ACCEPTED if fn is not None else M.MAV_RESULT_DENIED)
            if fn is not None:
                fn()
            return
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(cmd, M.MAV_RESULT_ACCEPTED)
            return self._send_version()
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            s = self.streams.get(int(p[0]))
            if s is None or not math.isfinite(p[1]):
                return self._ack(cmd, M.MAV_RESULT_DENIED)
            us = p[1]
            s[1] = None if us < 0 else (s[0] if us == 0 else us * 1e-6)
            s[2] = self.vehicle.t
            return self._ack(cmd, M.MAV_RESULT_ACCEPTED)
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            s = self.streams.get(int(p[0]))
            self._ack(cmd, M.MAV_RESULT_ACCEPTED if s is not None else M.MAV_RESULT_DENIED)
            if s is not None:
                self.mav.message_interval_send(int(p[0]), -1 if s[1] is None else int(s[1] * 1e6))
            return
        self.counts["commands_unsupported"] += 1
        self._ack(cmd, M.MAV_RESULT_UNSUPPORTED)

    def _set_mode_msg(self, m) -> None:
        main, sub = px4.split_custom_mode(m.custom_mode)
        self._switch(px4.mode_from_custom(main, sub))  # SET_MODE has no answer but the next heartbeat

    def _takeoff(self, alt: float) -> bool:
        if not self.armed or self.mode == "land":
            return False
        self._z_target = self._ground_z + alt
        self._z_ramp = self.vehicle.estimate().position[2]
        self.mode, self._hold = "takeoff", None
        self._text(f"takeoff to {alt:.2f} m")
        return True

    def _switch(self, key: str | None) -> bool:
        """Enter a mode on request (DO_SET_MODE, SET_MODE, LAND, RTL); False where PX4 would refuse."""
        if key is None:
            return False
        if key == "takeoff":
            return self._takeoff(self.takeoff_alt) if self.mode != "takeoff" else True
        if key == "offboard" and self.vehicle.t - self._last_sp_t > self.of_loss_t:
            return False  # PX4: no offboard without a setpoint stream
        if key in ("land", "rtl") and not self.armed:
            return False
        if key != self.mode:
            self._enter(key)
            self._text(f"mode {px4.MODES[key].name}")
        return True

    def _enter(self, key: str) -> None:
        self.mode = key
        self._hold = None
        self._settled_since = None

    def _disarm(self, why: str) -> None:
        if self.armed:
            self._text(f"disarmed ({why})")
        self.armed = False
        self._enter("posctl")
        self.vehicle.submit(StopSetpoint(self.vehicle.t))
        # the firmware's supervisor calls it landed after 2 s below idle (supervisor.c); a commander that fell
        # silent before then would read as a free fall and lock the motors until a reboot
        self._stop_until = self.vehicle.t + DISARM_STOP_S

    # ------------------------------------------------------------------ position targets
    def _set_target(self, m) -> None:
        veh = self.vehicle
        if not self.armed or self.mode in ("land", "rtl", "takeoff") or (
                self.mode != "offboard" and not self.cfg.offboard_on_setpoint):
            self.counts["setpoints_ignored"] += 1
            return
        mask, frame = m.type_mask, m.coordinate_frame
        if frame not in _BODY_FRAMES and frame not in _LOCAL_FRAMES:
            self.counts["setpoints_ignored"] += 1
            return
        use_xy = not mask & (_X | _Y)
        if bool(mask & _X) != bool(mask & _Y):  # x without y (or y without x): no such position
            use_xy = False
            self._refuse("xy", "position target: x and y must come together")
        use_z = not mask & _Z
        use_vxy = not mask & (_VX | _VY)
        use_vz = not mask & _VZ
        use_yaw = not mask & _YAW
        use_yr = not mask & _YAW_RATE and not use_yaw
        if (mask & _ACC) != _ACC:
            self._refuse("acc", "position target: acceleration/force not flown")
        fields = [m.x, m.y, m.z, m.vx, m.vy, m.vz, m.yaw, m.yaw_rate]
        if not all(math.isfinite(v) for v, u in zip(fields, (use_xy, use_xy, use_z, use_vxy, use_vxy, use_vz,
                                                             use_yaw, use_yr)) if u):
            self.counts["setpoints_ignored"] += 1
            return
        if not (use_xy or use_z or use_vxy or use_vz or use_yaw or use_yr):
            self.counts["setpoints_ignored"] += 1
            return
        e = veh.estimate()
        px, py, pz = e.position
        yaw = e.attitude[2]
        c, s = math.cos(yaw), math.sin(yaw)
        body = frame in _BODY_FRAMES
        t = veh.t
        # our world (z up): positions
        tx, ty, tz = m.x, -m.y, -m.z
        if body:  # an offset from here, yaw-aligned
            tx, ty = px + c * tx - s * ty, py + s * tx + c * ty
            tz = pz + tz
        elif frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
            tx, ty, tz = px + tx, py + ty, pz + tz
        fvx, fvy, fvz = m.vx, -m.vy, -m.vz
        yaw_rate_dps = -math.degrees(m.yaw_rate) if use_yr else 0.0
        if not (use_xy or use_z or use_yaw) and use_vxy and use_vz:
            # velocities only: the generic commander's world-velocity setpoint, as gatenav's backend flies
            wx, wy = (c * fvx - s * fvy, s * fvx + c * fvy) if body else (fvx, fvy)
            veh.submit(VelocityWorldSetpoint(wx, wy, fvz, yaw_rate_dps, t))
        else:
            sp = ControlSetpoint(velocity_body=body)
            if use_xy:
                sp.mode_xy, sp.x, sp.y = ABS, tx, ty
            else:
                sp.mode_xy = VELOCITY
                sp.vx, sp.vy = (fvx, fvy) if use_vxy else (0.0, 0.0)
            if use_z:
                sp.mode_z, sp.z = ABS, tz
            elif use_vz:
                sp.mode_z, sp.vz = VELOCITY, fvz
            else:
                sp.mode_z, sp.z = ABS, pz
            if use_yaw:
                sp.mode_yaw, sp.yaw_deg = ABS, -math.degrees(m.yaw)
            else:
                sp.yaw_rate_dps = yaw_rate_dps
            veh.submit_control(sp)
        self.counts["setpoints"] += 1
        self._last_sp_t = t
        if self.mode != "offboard":
            self._enter("offboard")
            self._text("mode OFFBOARD")
        # the echo says what is flown: velocities under a position are not (no feed-forward here)
        flown = (_ACC
                 | (0 if use_xy else _X | _Y) | (0 if use_z else _Z)
                 | (_VX | _VY if use_xy or not use_vxy else 0) | (_VZ if use_z or not use_vz else 0)
                 | (0 if use_yaw else _YAW) | (0 if use_yr else _YAW_RATE))
        self._flown = (frame, flown, m.x, m.y, m.z, m.vx, m.vy, m.vz, m.yaw, m.yaw_rate)
        self._send_target()

    def _refuse(self, key: str, text: str) -> None:
        self.counts["fields_refused"] += 1
        self._warn_once(key, text)

    def _send_target(self) -> None:
        if self._flown is None:
            return
        frame, mask, x, y, z, vx, vy, vz, yaw, yr = self._flown
        self.mav.position_target_local_ned_send(int(self.vehicle.t * 1000) & 0xFFFFFFFF, frame, mask, x, y, z,
                                                vx, vy, vz, 0, 0, 0, yaw, yr)

