"""The link servers' config sections (``sitl.crtp``, ``sitl.mavlink``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from gatenav.hal.config_base import Section as _Section


def host_port(text: str) -> tuple[str, int]:
    """``(host, port)`` of a ``host:port`` string; ValueError naming what is wrong."""
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) <= 65535:
        raise ValueError(f"want host:port with a port in 1..65535, got {text!r}")
    return host, int(port)


class SitlCrtpConfig(_Section):
    """The simulated Crazyflie answering CRTP over UDP, one packet per datagram (cflib's udp:// driver)."""

    enabled: bool = False
    host: str = "127.0.0.1"  # loopback unless told otherwise
    port: int = Field(19850, ge=0, le=65535)  # 19850: the CrazySim / cflib scan convention; 0 = any free port
    protocol_version: int = Field(10, ge=0, le=255)  # >= 9: cflib sends hover type 10, velocity-world type 8
    # fault injection: from this much simulated time on, the vehicle neither answers nor listens (the same
    # as a sitl.faults link_stop at this time without for_s; sitl.faults can also end it, and stop either link)
    silence_after_s: float | None = Field(None, ge=0)


class SitlMavlinkConfig(_Section):
    """The simulated vehicle speaking MAVLink 2 over UDP (a ground station or the mavlink backend connects)."""

    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = Field(14560, ge=0, le=65535)  # the vehicle listens here: clients use udpout:HOST:PORT
    # extra places that always get telemetry, "host:port" (QGroundControl listens on 127.0.0.1:14550)
    outputs: tuple[str, ...] = ()
    system_id: int = Field(1, ge=1, le=255)
    component_id: int = Field(1, ge=0, le=255)  # MAV_COMP_ID_AUTOPILOT1
    telemetry_rate_hz: float = Field(50.0, gt=0)  # ATTITUDE, LOCAL_POSITION_NED, DISTANCE_SENSOR, OPTICAL_FLOW_RAD
    slow_rate_hz: float = Field(2.0, gt=0)  # SYS_STATUS, BATTERY_STATUS
    signing_key_file: str | None = None  # 32-byte key (raw, or 64 hex digits); set: unsigned messages are refused
    tlog: str | None = None  # write every message sent and received to this .tlog (MAVProxy/QGC replay it)
    # no setpoint and no heartbeat from any client for this long while flying: the vehicle lands itself
    offboard_timeout_s: float = Field(1.0, gt=0)
    land_speed_mps: float = Field(0.3, gt=0)
    takeoff_speed_mps: float = Field(0.5, gt=0)
    silence_after_s: float | None = Field(None, ge=0)  # fault injection, as sitl.crtp.silence_after_s

    @field_validator("outputs")
    @classmethod
    def _host_ports(cls, outputs: tuple[str, ...]) -> tuple[str, ...]:
        for out in outputs:
            host_port(out)
        return outputs
