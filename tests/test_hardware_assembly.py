"""The hardware backends' shared HAL assembly and the MAVLink signing key reader, without a vehicle.

A stand-in link takes the place of cflib / pymavlink: what is checked is the assembly itself (the
UART from a URL, the tick hook, events reaching the HAL, the closing order, cleaning up after a
failed connection) and the key file formats both MAVLink sides read.
"""

from __future__ import annotations

import pytest

from gatenav.hal.backends.assembly import HardwareParts, assemble_hardware_hal
from gatenav.hal.config_base import ConfigError
from gatenav.hal.interfaces import ByteStream, Commander, FlowDeck, Imu, Motors, StateEstimator
from gatenav.hal.mavlink_signing import read_signing_key
from gatenav.hal.types import FlowDeckSample, MotorCommand, StateEstimate


class _Link:
    def __init__(self, log: list[str], clock, events, uart) -> None:
        self.log, self.clock, self.events, self.uart = log, clock, events, uart
        self.checks = 0

    def check(self) -> bool:
        self.checks += 1
        if self.checks == 1:
            self.events.put("link_lost", "stand-in")
        return True

    def report(self) -> dict:
        return {"backend": "stand-in", "checks": self.checks}

    def close(self) -> None:
        self.log.append("link")


class _Estimator(StateEstimator):
    def __init__(self, link: _Link, on_read) -> None:
        self.link, self.on_read = link, on_read

    def read(self) -> StateEstimate:
        self.on_read()
        return StateEstimate(self.link.clock.now(), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 0.0, self.link.check())


class _Nothing(Commander, Imu, FlowDeck, Motors):
    def send_hover(self, sp) -> None: ...
    def send_velocity_world(self, sp) -> None: ...
    def send_stop(self) -> None: ...

    def read(self):
        return FlowDeckSample(None, None)

    def set_override(self, pwm) -> None: ...


def _parts(link: _Link, on_read) -> HardwareParts:
    n = _Nothing()
    return HardwareParts(commander=n, estimator=_Estimator(link, on_read), imu=n, flow_deck=n, motors=n)


class _Tunnel(ByteStream):
    """A backend's own UART source with nothing to close (as mavlink's TUNNEL buffer)."""

    def write(self, data: bytes) -> int:
        return len(data)

    def read(self, max_bytes: int = 4096) -> bytes:
        return b""

    @property
    def in_waiting(self) -> int:
        return 0


def test_the_assembly_wires_tick_events_report_and_closes_link_before_uart():
    log: list[str] = []
    hal = assemble_hardware_hal("standin", uart_url="loop://", uart_baud=576000,
                                open_link=lambda c, e, u: _Link(log, c, e, u), parts=_parts)
    link = hal.link
    assert link.uart is hal.aideck_uart and hal.truth is None and hal.camera is None and hal.backend == "standin"
    hal.aideck_uart.write(b"gate")  # pyserial's loop:// echoes: the URL was opened at its baud
    assert hal.aideck_uart.read() == b"gate"
    hal.clock.sleep(0)  # the tick hook checks the link and hands its queued event to the HAL
    assert link.checks == 1 and [e.kind for e in hal.poll_events()] == ["link_lost"]
    assert hal.report() == {"backend": "stand-in", "checks": 1}
    uart_close = hal.aideck_uart.close
    hal.aideck_uart.close = lambda: (log.append("uart"), uart_close())
    hal.close()
    assert log == ["link", "uart"]


def test_a_bad_uart_url_names_the_backends_field_and_connects_nothing():
    opened = []
    with pytest.raises(ConfigError, match=r"^standin\.aideck_uart_url: "):
        assemble_hardware_hal("standin", uart_url="nosuchscheme://x", uart_baud=576000,
                              open_link=lambda *a: opened.append(a), parts=_parts)
    assert not opened


def test_a_backends_own_uart_source_is_used_and_not_closed():
    log: list[str] = []
    hal = assemble_hardware_hal("standin", uart_url="tunnel", uart_baud=1, uart_sources={"tunnel": _Tunnel},
                                open_link=lambda c, e, u: _Link(log, c, e, u), parts=_parts)
    assert isinstance(hal.aideck_uart, _Tunnel) and hal.link.uart is hal.aideck_uart
    hal.close()
    assert log == ["link"]


def test_a_failed_connection_or_part_closes_what_was_opened():
    closed: list[str] = []

    def refuse(clock, events, uart):
        uart_close = uart.close
        uart.close = lambda: (closed.append("uart"), uart_close())
        raise ConnectionError("no answer")

    with pytest.raises(ConnectionError):
        assemble_hardware_hal("standin", uart_url="loop://", uart_baud=576000, open_link=refuse, parts=_parts)
    assert closed == ["uart"]

    def broken_parts(link, on_read):
        raise RuntimeError("adapter")

    with pytest.raises(RuntimeError):
        assemble_hardware_hal("standin", uart_url=None, uart_baud=1,
                              open_link=lambda c, e, u: _Link(closed, c, e, u), parts=broken_parts)
    assert closed == ["uart", "link"]


def test_signing_keys_are_raw_or_hex_and_anything_else_is_refused(tmp_path):
    key = bytes(range(32))
    (tmp_path / "raw").write_bytes(key)
    (tmp_path / "hex").write_text(f"  {key.hex()}\n")
    (tmp_path / "short").write_bytes(key[:31])
    (tmp_path / "nothex").write_text("z" * 64)
    assert read_signing_key(tmp_path / "raw") == key
    assert read_signing_key(str(tmp_path / "hex")) == key
    for bad in ("short", "nothex"):
        with pytest.raises(ValueError, match="want 32 bytes or 64 hex digits"):
            read_signing_key(tmp_path / bad)
    with pytest.raises(OSError):
        read_signing_key(tmp_path / "missing")


def test_the_mavlink_backend_names_its_key_field_and_opens_no_uart_for_a_bad_key(tmp_path, monkeypatch):
    pytest.importorskip("pymavlink")
    import gatenav.hal.backends.assembly as assembly
    from gatenav.config import REPO_ROOT, load_config
    from gatenav.hal.backends.registry import build_hal

    opened = []
    real_open = assembly.open_stream

    def spy(url, baud):
        s = real_open(url, baud)
        opened.append(s)
        return s

    monkeypatch.setattr(assembly, "open_stream", spy)
    (tmp_path / "short.key").write_bytes(bytes(31))
    for key, why in ((tmp_path / "short.key", "want 32 bytes"), (tmp_path / "missing.key", "No such file")):
        cfg = load_config(REPO_ROOT / "configs" / "mavlink_sitl.yaml",
                          {"mavlink.signing_key_file": str(key), "mavlink.aideck_uart_url": "loop://"})
        with pytest.raises(ConfigError, match=rf"^mavlink\.signing_key_file: .*{why}"):
            build_hal(cfg)
    assert len(opened) == 2 and all(not s.port.is_open for s in opened)
