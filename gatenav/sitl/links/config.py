"""The link servers' config sections (``sitl.crtp``, ``sitl.mavlink``, ``sitl.aideck_wifi``)."""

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
    # crtp.h CRTP_PROTOCOL_VERSION 12 (the supervisor port); >= 9: cflib sends hover type 10, velocity-world 8
    protocol_version: int = Field(12, ge=0, le=255)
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
    # Link loss, as PX4's commander (commander_params.c). In OFFBOARD with no setpoint for offboard_timeout_s
    # (COM_OF_LOSS_T, PX4 default 1 s): offboard_loss_action (COM_OBL_RC_ACT). No valid message at all from a
    # ground station for datalink_timeout_s (COM_DL_LOSS_T, PX4 default 10 s): datalink_loss_action (NAV_DLL_ACT;
    # PX4's default is "none", ours "land": the SITL has no RC pilot to take over). A 1 Hz ground-station
    # heartbeat (gatenav's mavlink backend, MAVProxy, QGC) keeps the data link alive.
    offboard_timeout_s: float = Field(1.0, gt=0)
    offboard_loss_action: Literal["hold", "land", "return", "disarm"] = "hold"
    datalink_timeout_s: float = Field(10.0, gt=0)
    datalink_loss_action: Literal["none", "hold", "land", "return", "disarm"] = "land"
    offboard_on_setpoint: bool = True  # a setpoint while armed switches to OFFBOARD (PX4 wants a mode switch)
    takeoff_height_m: float = Field(1.0, gt=0)  # MIS_TAKEOFF_ALT: NAV_TAKEOFF without an altitude
    land_speed_mps: float = Field(0.3, gt=0)  # MPC_LAND_SPEED
    takeoff_speed_mps: float = Field(0.5, gt=0)  # MPC_TKO_SPEED
    # GLOBAL_POSITION_INT / HOME_POSITION: the world origin's place on Earth (PX4 SITL's default home, Zurich)
    origin_lat_deg: float = Field(47.397742, ge=-90, le=90)
    origin_lon_deg: float = Field(8.545594, ge=-180, le=180)
    origin_alt_m: float = 488.0
    # receive budget: at most rx_cpu_share of the wall time passing, at most rx_budget_ms and rx_max_datagrams a
    # poll; in a flood the excess is read and dropped (counted: rx_dropped) so the simulation keeps its pace
    rx_max_datagrams: int = Field(64, ge=1)
    rx_budget_ms: float = Field(1.0, gt=0)
    rx_cpu_share: float = Field(0.25, gt=0, le=1)
    silence_after_s: float | None = Field(None, ge=0)  # fault injection, as sitl.crtp.silence_after_s

    @field_validator("outputs")
    @classmethod
    def _host_ports(cls, outputs: tuple[str, ...]) -> tuple[str, ...]:
        for out in outputs:
            host_port(out)
        return outputs


class SitlAideckWifiConfig(_Section):
    """The AI-deck's ESP32 serving CPX over TCP (its Wi-Fi): the GAP8's packets to the host, as on the deck."""

    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = Field(5000, ge=0, le=65535)  # 5000: the ESP32's CPX port (aideck-esp-firmware main/wifi.c); 0 = any free
    # the GAP8 app sends each detection (and its status heartbeat) to the host as well as the STM32
    send_detections: bool = True
    # the camera's frames as the AI-deck examples' wifi-img-streamer sends them (header + 1020-byte chunks,
    # raw greyscale at the camera's output size and rate), while a client is connected; with
    # send_detections as well, detections go between frames, never inside one
    stream_images: bool = False
    # bytes queued for a client that does not read: beyond this, new packets are dropped (counted); the real
    # ESP32 blocks its router instead (a 2-deep queue, main/wifi.c), stalling the GAP8's sends
    max_queued_bytes: int = Field(1 << 20, ge=4096)
    # fault injection: from this much simulated time on, the deck sends nothing and drops what it gets (the Wi-Fi
    # out of range with the TCP connection still up)
    silence_after_s: float | None = Field(None, ge=0)
