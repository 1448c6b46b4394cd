"""Shared helpers for the SITL flight tests: build a HAL, take off, hold setpoints."""

from __future__ import annotations

import math

from gatenav.config import load_config, DEFAULT_CONFIG
from gatenav.hal.backends.registry import build_hal
from gatenav.hal.types import HoverSetpoint


def sitl_hal(world: str = "empty_room", camera: bool = False, **overrides):
    # the vehicle tests use the oracle: what they check must not hang on the trained detector
    ov = {"sitl.world": world, "sitl.sensors.camera.enabled": camera, "sitl.gap8.detector": "oracle"}
    ov.update(overrides)
    return build_hal(load_config(DEFAULT_CONFIG, ov))


def wait_valid(hal, timeout_s: float = 5.0) -> None:
    while not hal.estimator.read().valid:
        assert hal.clock.now() < timeout_s, "estimator never became valid"
        hal.clock.sleep(0.01)


def hold(hal, seconds: float, vx=0.0, vy=0.0, yaw_rate=0.0, z=1.0, rate_hz=100.0, every=None):
    """Send one hover setpoint per control tick for ``seconds``; call ``every(hal)`` each tick."""
    n = int(round(seconds * rate_hz))
    for _ in range(n):
        hal.commander.send_hover(HoverSetpoint(vx, vy, yaw_rate, z, hal.clock.now()))
        if every is not None:
            every(hal)
        hal.clock.sleep(1.0 / rate_hz)


def takeoff(hal, z: float = 1.0, speed: float = 0.5, settle_s: float = 2.0) -> None:
    wait_valid(hal)
    zsp = hal.estimator.read().position[2]
    while zsp < z:
        zsp = min(z, zsp + speed * 0.01)
        hold(hal, 0.01, z=zsp)
    hold(hal, settle_s, z=z)


def yaw_of(truth) -> float:
    return math.degrees(truth.attitude[2])
