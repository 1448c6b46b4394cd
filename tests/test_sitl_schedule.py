"""The SITL's tick schedule: devices run at their rates, in their declared order, counted over a second."""

from __future__ import annotations

import math

from collections import Counter, defaultdict

import pytest

from gatenav.sitl.schedule import STAGES, Schedule
from sitl_helpers import sitl_hal

HZ = 500.0


def _run(sched: Schedule, ticks: int) -> None:
    for k in range(ticks):
        sched.run(k, k / HZ)


def test_rates_and_order_over_one_simulated_second():
    log: list[tuple[int, str]] = []
    tick = [0]
    s = Schedule(HZ)

    def dev(name):
        return lambda: log.append((tick[0], name))

    s.add("physics", "physics", dev("physics"))
    s.add("imu", "imu", dev("imu"), rate_hz=500.0)
    s.add("predict", "predict", dev("predict"), rate_hz=100.0, start_tick=1)
    s.add("tof", "sensors", dev("tof"), period_s=1.0 / 40.0)
    s.add("flow", "sensors", dev("flow"), every=5, start_tick=1)
    s.add("position", "control", dev("position"), rate_hz=100.0)
    s.add("slow", "links", dev("slow"), rate_hz=2.0)
    for k in range(500):
        tick[0] = k
        s.run(k, k / HZ)
    n = Counter(name for _, name in log)
    assert n == {"physics": 500, "imu": 500, "predict": 99, "tof": 40, "flow": 99, "position": 100, "slow": 2}
    at = defaultdict(list)
    for k, name in log:
        at[k].append(name)
    assert at[0] == ["imu", "tof", "position", "physics", "slow"]  # nothing to integrate yet: no predict, no flow
    assert at[5] == ["imu", "predict", "flow", "position", "physics"]
    assert at[25] == ["imu", "predict", "tof", "flow", "position", "physics"]  # stage order, not registration
    assert at[13] == ["imu", "tof", "physics"]  # 40 Hz by time: 13 * 2 ms is past 25 ms
    assert at[250] == ["imu", "predict", "tof", "flow", "position", "physics", "slow"]
    tof_ticks = [k for k, name in log if name == "tof"]
    assert all(k / HZ + 1e-12 >= i / 40.0 > (k - 1) / HZ for i, k in enumerate(tof_ticks))  # the first tick due


def test_a_device_added_later_is_one_entry_in_its_stage():
    order: list[str] = []
    s = Schedule(HZ)
    s.add("physics", "physics", lambda: order.append("physics"))
    s.add("judge", "judge", lambda: order.append("judge"))
    _run(s, 1)
    s.add("baro", "sensors", lambda: order.append("baro"), rate_hz=50.0)  # a new sensor, registered later
    s.add("imu", "imu", lambda: order.append("imu"))
    order.clear()
    _run(s, 10)
    assert order[:4] == ["imu", "baro", "physics", "judge"]
    assert order.count("baro") == 1 and len(order) == 31
    assert [e.name for e in s.entries()] == ["imu", "baro", "physics", "judge"]
    assert "every 10 ticks" in s.table() and s.table().splitlines()[2].split()[:2] == ["imu", "imu"]


def test_a_rate_that_does_not_divide_the_physics_rate_is_refused():
    s = Schedule(HZ)
    with pytest.raises(ValueError, match="must divide the physics rate"):
        s.add("tof", "sensors", lambda: None, rate_hz=40.0)
    with pytest.raises(ValueError, match="unknown stage"):
        s.add("x", "later", lambda: None)
    s.add("x", "imu", lambda: None)
    with pytest.raises(ValueError, match="twice"):
        s.add("x", "judge", lambda: None)
    # the world's moving parts first, then the firmware's order from the IMU to the judge
    assert STAGES[:2] == ("world", "imu") and STAGES[-1] == "judge"


def test_the_simulation_runs_its_devices_at_their_rates_in_the_firmware_order():
    """Counting the real devices' calls over one simulated second (ticks 0..499) of a default SITL."""
    with sitl_hal("two_gates", camera=True, **{"sitl.sensors.camera.render": False}) as hal:
        sim = hal.sim
        calls: list[tuple[int, str]] = []

        def spy(fn, name):
            def wrapper(*a, **kw):
                calls.append((round(sim.schedule.now * HZ), name))  # the tick it runs in
                return fn(*a, **kw)
            return wrapper

        class Spy:
            """Stands in for one of the simulation's parts; counts the calls of one method."""

            def __init__(self, inner, method, name):
                self._inner, self._method, self._call = inner, method, spy(getattr(inner, method), name)

            def __getattr__(self, attr):
                return self._call if attr == self._method else getattr(self._inner, attr)

        # the devices look their parts up on the simulation at each call
        for part, method, name in [("imu", "sample_motion", "imu"), ("estimator", "predict", "predict"),
                                   ("tof", "sample", "tof"), ("flow", "sample", "flow"),
                                   ("commander", "current", "commander"), ("camera", "on_tick", "camera"),
                                   ("gap8", "on_tick", "gap8"), ("vehicle", "actuate", "actuate"),
                                   ("judge", "update", "gates")]:
            setattr(sim, part, Spy(getattr(sim, part), method, name))
        sim.cascade = Spy(Spy(sim.cascade, "position_step", "position"), "attitude_step_arrays", "attitude")
        sim._range_down = spy(sim._range_down, "ray")
        hal.clock.sleep(1.0)
        assert sim.tick == 500
        assert sim.battery.t == pytest.approx(sim.t - 1 / HZ)  # the battery kept up with the ticks
        n = Counter(name for _, name in calls)
        ticks = {name: {k for k, m in calls if m == name} for name in n}
        # motors, the battery's draw and the wrench are one compiled call a tick (vehicle.actuate)
        assert n["imu"] == n["commander"] == n["attitude"] == n["actuate"] == 500
        assert n["gates"] == 500  # the judge is asked every tick (its ball answers inside: judge.py)
        # the camera and the GAP8 are asked at their events only (their next_event): the 30 captures, each
        # frame's delivery 20 ms later, and for the GAP8 each new frame and its release after the inference
        cam = sim.sc.sensors.camera
        captures = [math.ceil(k * HZ / cam.rate_hz - 1e-9) for k in range(int(cam.rate_hz))]
        delivered = [c + round(cam.latency_s * HZ) for c in captures]
        assert sorted(ticks["camera"]) == sorted(set(captures) | {d for d in delivered if d < HZ})
        released = {d + round(sim.sc.gap8.inference_latency_s * HZ) for d in delivered}
        assert {d for d in delivered if d < HZ} | {r for r in released if r < HZ} <= ticks["gap8"]
        assert n["gap8"] < 100
        assert n["predict"] == n["flow"] == 99 and min(ticks["flow"]) == 5
        assert n["position"] == 100 and n["tof"] == 40
        assert n["ray"] == len(ticks["tof"] | ticks["flow"])  # one ray cast for both
        at25 = [name for k, name in calls if k == 25]  # the GAP8 releases the frame delivered at tick 10
        assert at25 == ["imu", "predict", "ray", "tof", "flow", "commander", "position", "attitude",
                        "gap8", "actuate", "gates"]
        at10 = [name for k, name in calls if k == 10]  # the first frame delivered, and the GAP8 takes it
        assert at10 == ["imu", "predict", "ray", "flow", "commander", "position", "attitude", "camera",
                        "gap8", "actuate", "gates"]
        names = [e.name for e in sim.schedule.entries()]
        assert names == ["imu", "estimator.predict", "tof", "flow", "high_level", "commander", "supervisor",
                         "supervisor.apply", "position", "attitude", "camera",
                         "gap8", "physics", "contacts", "gates"]


def test_a_simulation_with_a_rate_off_the_physics_grid_is_refused():
    # the config refuses it (one line naming the field) before the schedule would
    with pytest.raises(ValueError, match=r"sitl\.sensors\.flow\.rate_hz: 30 Hz must divide sitl\.physics\.rate_hz \(500 Hz\)"):
        sitl_hal(**{"sitl.sensors.flow.rate_hz": 30.0})


def test_a_stall_in_realtime_slips_the_clock_instead_of_racing_through_it():
    """Paced to the wall clock, a stall longer than the catch-up cap is let go by (and counted): the vehicle
    must not see half a second of wall time squeezed into no simulated time, which a link client would
    read as silence (the watchdog's level-out, PX4's offboard loss)."""
    import time as _time

    from gatenav.config import load_config
    from gatenav.sitl.simulator import Simulation

    sim = Simulation(load_config(None, {"sitl.realtime": True, "sitl.sensors.camera.enabled": False}))
    try:
        sim.run_until(0.1)
        before = sim.realtime_slip_s  # a busy machine may already have stalled a little
        _time.sleep(0.6)  # the machine stalls
        sim.run_until(0.2)
        assert sim.realtime_slip_s - before >= 0.4  # ~0.5 s let go by (the cap is 0.1 s), not raced through
    finally:
        sim.close()
