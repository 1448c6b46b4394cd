"""The hardware backends' config sections: ``crazyflie`` (cflib) and ``mavlink`` (pymavlink)."""

from __future__ import annotations

from typing import Literal

import re

from pydantic import Field, field_validator, model_validator

from gatenav.hal.config_base import FieldError, registered
from gatenav.hal.config_base import Section as _Section

# the link drivers cflib 0.1.x picks by the URI's scheme (cflib/crtp/*driver.py)
CFLIB_SCHEMES = ("radio", "usb", "udp", "tcp", "serial", "prrt", "debug")
# pymavlink's mavlink_connection: these prefixes take host:port (mavutil.py); any other string with no
# colon is a serial device or a log file, and one with a colon is read as udp host:port
_MAVLINK_NET_PREFIXES = ("tcp:", "tcpin:", "udpin:", "udpout:", "udpbcast:", "udp:", "mcast:")
_MAVLINK_OTHER_PREFIXES = ("uds:", "unix:", "ws:", "wss:", "wsserver:", "csv:")


def wifi_host_port(address: str) -> tuple[str, int]:
    """``(host, port)`` of ``crazyflie.aideck_wifi_address``; ValueError saying what is wrong."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) <= 65535:
        raise ValueError(f"want host:port with a port in 1..65535 (the AI-deck in AP mode: 192.168.4.1:5000), "
                         f"got {address!r}")
    return host, int(port)


class CrazyflieConfig(_Section):
    """backend: crazyflie -- a Crazyflie through cflib (radio, USB, or the SITL's CRTP server)."""

    uri: str = "radio://0/80/2M/E7E7E7E7E7"  # SITL: udp://127.0.0.1:19850
    # the AI-deck's detections: a pyserial URL (USB-UART on the GAP8's UART: /dev/ttyUSB0; SITL: socket://...)
    aideck_uart_url: str | None = None
    aideck_uart_baud: int = Field(576000, gt=0)
    # where the AI-deck's detections come from: uart (aideck_uart_url: a wire on the GAP8's UART, so tethered)
    # or wifi (CPX over TCP to the deck's ESP32, aideck_wifi_address: what an untethered drone uses)
    aideck: Literal["uart", "wifi"] = "uart"
    # host:port of the deck's CPX server: 192.168.4.1:5000 with the deck as an access point (aideck-gap8-examples
    # opencv-viewer.py defaults); the deck's DHCP address on your network otherwise; SITL: sitl.aideck_wifi
    aideck_wifi_address: str = "192.168.4.1:5000"
    # detections: the GAP8 runs the network and sends its detections to the host; stream: the GAP8 streams
    # its camera (the wifi-img-streamer's format) and this side runs aideck_wifi_detector on each frame
    aideck_wifi_mode: Literal["detections", "stream"] = "detections"
    aideck_wifi_detector: str = "cnn"  # stream mode: a network of the detector registry (as sitl.gap8.detector)
    aideck_wifi_precision: Literal["float", "int8"] = "int8"
    aideck_wifi_weights: str | None = None  # stream mode: a .pt / .onnx file; None: the shipped weights
    log_period_ms: int = Field(10, ge=10, le=2540)  # cflib log periods are in 10 ms units
    connect_timeout_s: float = Field(20.0, gt=0)
    link_timeout_s: float = Field(0.5, gt=0)  # no log packet for this long: link_lost, estimate invalid
    reset_estimator: bool = True  # kalman.resetEstimation before flight, as the cflib examples do
    max_position_variance: float = Field(0.01, gt=0)  # kalman.varP{X,Y,Z} below this: estimate valid
    low_battery_v: float = Field(3.3, gt=0)  # or pm.state == lowPower
    params: dict[str, float] = Field(default_factory=dict)  # set through cflib after connecting
    rw_cache: str | None = None  # cflib TOC cache folder

    @field_validator("uri")
    @classmethod
    def _cflib_uri(cls, uri: str) -> str:
        if not re.match(rf"^({'|'.join(CFLIB_SCHEMES)})://.+", uri):
            raise ValueError(f"{uri!r} is not a cflib link URI (want one of {', '.join(s + '://' for s in CFLIB_SCHEMES)}, "
                             "e.g. radio://0/80/2M/E7E7E7E7E7 or udp://127.0.0.1:19850)")
        return uri

    @field_validator("aideck_wifi_address")
    @classmethod
    def _host_port(cls, address: str) -> str:
        wifi_host_port(address)
        return address

    @field_validator("aideck_wifi_detector")
    @classmethod
    def _network(cls, name: str) -> str:
        from gatenav.perception.registry import detector_choices

        if name == "oracle":  # the SITL's oracle projects the simulator's ground truth, which a host never has
            raise ValueError("the oracle runs only inside the SITL (sitl.gap8.detector); the host runs a network: "
                             + ", ".join(detector_choices()))
        return registered(name, detector_choices(), "detector")

    @model_validator(mode="after")
    def _one_aideck_link(self) -> "CrazyflieConfig":
        if self.aideck == "wifi" and self.aideck_uart_url:
            raise FieldError("aideck_uart_url", f"{self.aideck_uart_url!r} is set but crazyflie.aideck is wifi "
                             "(the detections come from aideck_wifi_address): unset one")
        return self


class MavlinkConfig(_Section):
    """backend: mavlink -- a MAVLink 2 vehicle through pymavlink."""

    connection: str = "udpout:127.0.0.1:14560"  # any pymavlink string: udpin:, udpout:, tcp:, /dev/ttyACM0
    baud: int = Field(57600, gt=0)  # serial links only
    source_system: int = Field(255, ge=1, le=255)  # a ground station
    source_component: int = Field(190, ge=0, le=255)  # MAV_COMP_ID_MISSIONPLANNER
    target_system: int = Field(1, ge=1, le=255)
    target_component: int = Field(1, ge=0, le=255)
    frame: Literal["body_ned", "body_frd"] = "body_ned"  # SET_POSITION_TARGET_LOCAL_NED frame (8 or 12)
    # 1 Hz, as MAVProxy/QGC: PX4 (and the SITL) call the data link lost after COM_DL_LOSS_T 10 s of silence
    heartbeat_rate_hz: float = Field(1.0, gt=0)
    heartbeat_timeout_s: float = Field(1.5, gt=0)  # no vehicle heartbeat for this long: link_lost, estimate invalid
    telemetry_timeout_s: float = Field(0.5, gt=0)  # LOCAL_POSITION_NED older than this: estimate invalid
    connect_timeout_s: float = Field(20.0, gt=0)
    signing_key_file: str | None = None
    auto_arm: bool = True  # arm with MAV_CMD_COMPONENT_ARM_DISARM before the first setpoint
    # the hover setpoint's absolute height becomes a vertical speed on this side: vz = kp (z* - z)
    height_kp: float = Field(1.5, gt=0)
    max_vz_mps: float = Field(0.5, gt=0)
    aideck_uart_url: str | None = None  # detections over a pyserial URL, as for crazyflie
    aideck_uart_baud: int = Field(576000, gt=0)

    @field_validator("connection")
    @classmethod
    def _pymavlink_string(cls, conn: str) -> str:
        if not conn or conn.startswith(_MAVLINK_OTHER_PREFIXES):
            if not conn:
                raise ValueError("empty (want e.g. udpout:127.0.0.1:14560, tcp:127.0.0.1:5760 or /dev/ttyACM0)")
            return conn
        prefix = next((p for p in _MAVLINK_NET_PREFIXES if conn.startswith(p)), None)
        if prefix is None and ":" not in conn:
            return conn  # a serial device (/dev/ttyACM0, COM3) or a log file
        rest = conn[len(prefix):] if prefix else conn
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or int(port) > 65535:
            raise ValueError(f"{conn!r}: want {prefix or 'udp:'}HOST:PORT with a port in 0..65535 "
                             "(e.g. udpout:127.0.0.1:14560, tcp:127.0.0.1:5760) or a serial device")
        return conn
