"""The SITL vehicle end to end: real PyBullet, sensors, estimator and firmware.

Control uses the onboard estimate only; ground truth is read to judge.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_helpers import hold, sitl_hal, takeoff, wait_valid, yaw_of


def test_hover_30s_on_estimate_holds_height_and_barely_drifts():
    with sitl_hal() as hal:
        takeoff(hal, 1.0)
        start = hal.truth.read().position
        zs, xy = [], []

        def record(h):
            tr = h.truth.read()
            zs.append(tr.position[2])
            xy.append(tr.position[:2])

        hold(hal, 30.0, z=1.0, every=record)
        rms = math.sqrt(np.mean((np.array(zs) - 1.0) ** 2))
        drift = np.linalg.norm(np.array(xy[-1]) - np.array(start[:2]))
        assert rms < 0.03, f"height RMS {rms:.3f} m"
        assert drift < 0.3, f"horizontal drift {drift:.3f} m"
        assert not hal.sim.crashed


def test_forward_step_reached_within_1s_and_tracked():
    with sitl_hal() as hal:
        takeoff(hal, 1.0)
        t0 = hal.clock.now()
        speeds = []
        hold(hal, 3.0, vx=0.5, every=lambda h: speeds.append((h.clock.now() - t0, h.truth.read().velocity[0])))
        speeds = np.array(speeds)
        reached = speeds[speeds[:, 1] >= 0.45, 0]
        assert reached.size and reached[0] <= 1.0, f"90% of 0.5 m/s first reached at {reached[:1]} s"
        tail = speeds[speeds[:, 0] >= 1.5, 1]
        assert np.max(np.abs(tail - 0.5)) < 0.1, f"tracking error up to {np.max(np.abs(tail - 0.5)):.3f} m/s"


def test_yaw_turn_90_at_90dps_ends_within_5deg():
    with sitl_hal() as hal:
        takeoff(hal, 1.0)
        yaw0 = yaw_of(hal.truth.read())
        hold(hal, 1.0, yaw_rate=90.0)
        hold(hal, 2.0)
        turned = (yaw_of(hal.truth.read()) - yaw0 + 180.0) % 360.0 - 180.0
        assert abs(turned - 90.0) < 5.0, f"turned {turned:.1f} deg"


def test_watchdog_levels_out_after_500ms_and_stops_motors_after_2s():
    with sitl_hal() as hal:
        takeoff(hal, 1.0)
        hold(hal, 1.5, vx=0.6)  # moving and tilted when the link goes quiet
        t_last = hal.clock.now()
        kinds = []
        hal.poll_events()
        hal.clock.sleep(0.45)
        assert hal.sim.commander.state == "active"
        hal.clock.sleep(0.15)  # 0.6 s without a setpoint
        assert hal.sim.commander.state == "levelled"
        hal.clock.sleep(0.5)
        tr = hal.truth.read()
        assert abs(math.degrees(tr.attitude[0])) < 3 and abs(math.degrees(tr.attitude[1])) < 3  # levelled
        assert abs(tr.position[2] - 1.0) < 0.15  # holding height
        assert max(hal.motors.read().pwm) > 20000
        hal.clock.sleep(t_last + 2.05 - hal.clock.now())
        assert hal.motors.read().pwm == (0, 0, 0, 0)
        kinds = [e.kind for e in hal.poll_events()]
        assert kinds[:2] == ["watchdog_levelled", "watchdog_shutdown"]


def test_flying_into_a_wall_is_a_crash():
    with sitl_hal() as hal:  # empty_room: walls 3 m from the centre
        takeoff(hal, 1.0, settle_s=1.0)
        hal.poll_events()
        for _ in range(20):
            hold(hal, 0.5, vx=1.0)
            if hal.sim.crashed:
                break
        events = [e for e in hal.poll_events() if e.kind == "crash"]
        assert hal.sim.crashed and events
        assert events[0].data["kind"] == "wall"


def test_the_simulation_events_are_one_queue_that_the_hal_drains_in_order():
    from gatenav.hal.types import VehicleEvent

    with sitl_hal() as hal:
        sim = hal.sim
        takeoff(hal, 1.0, settle_s=0.2)
        hal.poll_events()
        hal.post_event(VehicleEvent(hal.clock.now(), "note", "posted by the flight side"))
        assert len(sim.events) == 1  # the HAL posts to the simulation's own queue
        hal.clock.sleep(3.0)  # no setpoint: the watchdog levels, stops the motors at 2 s; it drops to the floor
        assert len(sim.events) >= 3
        events = hal.poll_events()
        assert len(sim.events) == 0 and hal.poll_events() == []
        kinds = [e.kind for e in events]
        assert kinds[:3] == ["note", "watchdog_levelled", "watchdog_shutdown"], kinds
        assert "touchdown" in kinds or "crash" in kinds
        stamps = [e.timestamp for e in events]
        assert stamps == sorted(stamps) and all(abs(t * 500 - round(t * 500)) < 1e-6 for t in stamps[1:])


def _trajectory(seed: int, camera: bool = False):
    with sitl_hal(camera=camera, seed=seed) as hal:
        rows = []
        takeoff(hal, 1.0, settle_s=0.5)
        hold(hal, 1.0, vx=0.3, yaw_rate=30.0,
             every=lambda h: rows.append(h.truth.read().position + h.estimator.read().position))
        frame = hal.camera.read() if camera else None
        return np.array(rows), (frame.image.copy() if frame is not None else None)


def test_same_seed_same_flight_bit_for_bit():
    a, _ = _trajectory(3)
    b, _ = _trajectory(3)
    c, _ = _trajectory(4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_same_seed_same_flight_with_camera():
    a, fa = _trajectory(5, camera=True)
    b, fb = _trajectory(5, camera=True)
    assert fa is not None and fa.dtype == np.uint8
    assert np.array_equal(a, b) and np.array_equal(fa, fb)


def test_estimator_error_under_10cm_over_60s_flight():
    with sitl_hal() as hal:
        errs = []

        def err(h):
            e, t = h.estimator.read().position, h.truth.read().position
            errs.append(math.dist(e, t))

        takeoff(hal, 1.0)
        pattern = [(0.5, 0, 0), (0, 0.5, 0), (-0.5, 0, 0), (0, -0.5, 0), (0, 0, 45.0), (0.3, 0.3, 0)]
        while hal.clock.now() < 62.0:
            for vx, vy, yr in pattern:
                hold(hal, 2.0, vx=vx, vy=vy, yaw_rate=yr, every=err)
                hold(hal, 1.0, every=err)
        assert max(errs) < 0.10, f"max estimator error {max(errs):.3f} m"
