"""The hot path's calls without numba's per-call dispatch (``kernels.direct``) and without numpy's per-call
overhead (the battery's curve): the same results, bit for bit, as the calls they replace.

The flight test is the property that matters: a simulation whose kernels are called through their
dispatchers (``kernels.direct`` made the identity) logs the same rows as the default one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gatenav.sitl import kernels
from gatenav.sitl.battery import _OCV, _SOC, ocv
from gatenav.sitl.sensors import imu_kernel


def _imu_args(out):
    st = np.zeros(imu_kernel.N_ST)
    st[imu_kernel.GSTD] = st[imu_kernel.ASTD] = 0.1
    rows = np.random.default_rng(3).standard_normal((64, 9))
    R = (0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    return [st, rows, 0.25, (0.1, -0.2, 0.3), (1.0, 2.0, 3.0), (1.1, 1.9, 2.5), 500.0, 9.81, R, out]


def test_a_direct_call_is_the_dispatchers_call_bit_for_bit():
    out_a, out_b = np.zeros(6), np.zeros(6)
    a, b = _imu_args(out_a), _imu_args(out_b)
    fast = kernels.direct(imu_kernel.sample_motion, *a)
    assert fast is not imu_kernel.sample_motion  # a compiled entry, not the dispatcher
    for _ in range(10):
        assert fast(*a) == imu_kernel.sample_motion(*b)
    assert out_a.tobytes() == out_b.tobytes() and np.all(out_a != 0.0)
    assert a[0].tobytes() == b[0].tobytes()  # the state it advances in place


def test_a_direct_call_refuses_float32_arrays_and_tuples_of_another_length():
    # what it does not check (an array's rank, layout, an int64 for a float64) is why only the hot path's
    # own buffers go in
    args = _imu_args(np.zeros(6))
    fast = kernels.direct(imu_kernel.sample_motion, *args)
    for k, bad in ((0, args[0].astype(np.float32)), (3, (0.1, 0.2)), (3, [0.1, 0.2, 0.3]), (9, np.zeros(6, np.float32))):
        wrong = list(args)
        wrong[k] = bad
        with pytest.raises(TypeError):
            fast(*wrong)


def test_the_battery_curve_is_numpys_interp_bit_for_bit():
    rng = np.random.default_rng(0)
    xs = np.concatenate([rng.random(20_000), _SOC, np.nextafter(_SOC, 2.0), np.nextafter(_SOC, -1.0),
                         [-1.0, 2.0, -0.0, 1e-300]])
    for x in xs.tolist():
        want = float(np.interp(x, _SOC, _OCV))
        got = ocv(x)
        assert got == want and math.copysign(1.0, got) == math.copysign(1.0, want), x
    assert math.isnan(ocv(math.nan))


def test_a_flight_is_the_same_with_the_kernels_dispatched(monkeypatch):
    from gatenav.config import load_config
    from gatenav.mission.runner import flightlog, run_mission

    def fly() -> list:
        rows = []
        orig = flightlog.FlightLog.append

        def append(self, *a, **k):
            orig(self, *a, **k)
            rows.append(self.rows[-1])

        with monkeypatch.context() as m:
            m.setattr(flightlog.FlightLog, "append", append)
            s = run_mission(load_config(None, {"mission.gates.duration_s": 8.0, "sitl.gap8.detector": "oracle",
                                               "sitl.sensors.camera.render": False}), out=None)
        assert s["gates_passed"] >= 1
        return rows

    direct = fly()
    monkeypatch.setattr(kernels, "direct", lambda dispatcher, *example: dispatcher)
    dispatched = fly()
    assert len(direct) > 500 and repr(direct) == repr(dispatched)


def test_pybullets_positional_client_id_is_the_keyword_one():
    """The tick's PyBullet calls pass the client id positionally (cheaper to parse): the same state as with
    the keyword, on a second client (id 1) while client 0 has no such body (a call that fell to client 0
    would raise, or leave client 1's body where it was)."""
    import pybullet as pb

    def fly(keyword: bool):
        c0, c1 = pb.connect(pb.DIRECT), pb.connect(pb.DIRECT)
        try:
            assert c1 != c0
            col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.05, 0.05, 0.015], physicsClientId=c1)
            body = pb.createMultiBody(0.03, col, basePosition=(0, 0, 1), physicsClientId=c1)
            kw = {"physicsClientId": c1}
            pos = () if keyword else (c1,)
            out = []
            for i in range(20):
                pb.applyExternalForce(body, -1, (0.01 * i, 0.0, 0.5), (0, 0, 1), pb.WORLD_FRAME, *pos, **(kw if keyword else {}))
                pb.applyExternalTorque(body, -1, (0.0, 1e-5, 1e-4), pb.WORLD_FRAME, *pos, **(kw if keyword else {}))
                pb.stepSimulation(*pos, **(kw if keyword else {}))
                out.append((pb.getBasePositionAndOrientation(body, *pos, **(kw if keyword else {})),
                            pb.getBaseVelocity(body, *pos, **(kw if keyword else {}))))
            with pytest.raises(pb.error):
                pb.getBasePositionAndOrientation(body, c0)
            return out
        finally:
            pb.disconnect(c0)
            pb.disconnect(c1)

    by_keyword, by_position = fly(True), fly(False)
    assert by_position == by_keyword
    assert by_position[-1][0][0] != (0.0, 0.0, 1.0)  # it moved


def test_a_simulation_binds_its_tick_to_the_compiled_entries():
    from gatenav.config import load_config
    from gatenav.sitl import vehicle_kernel
    from gatenav.sitl.estimator import front_kernel
    from gatenav.sitl.firmware import pid_kernel
    from gatenav.sitl.simulator import Simulation

    sim = Simulation(load_config(None, {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.render": False}))
    try:
        bound = {"imu": (sim.imu._motion, imu_kernel.sample_motion),
                 "estimator": (sim.estimator._on_imu_array, front_kernel.on_imu_array),
                 "attitude": (sim.cascade._attitude_arrays, pid_kernel.attitude_step_arrays),
                 "actuate": (sim.vehicle._actuate, vehicle_kernel.actuate_tuples),
                 "body frame": (sim._body_frame, vehicle_kernel.body_frame),
                 # the 100 Hz ones
                 "prediction sums": (sim.estimator._take_prediction_sums, front_kernel.take_prediction_sums),
                 "flow sums": (sim.estimator._take_flow_sums, front_kernel.take_flow_sums),
                 "to world": (sim.estimator._to_world, front_kernel.to_world),
                 "rpy": (sim.estimator._rpy_into, front_kernel.rpy_into),
                 "position": (sim.cascade._position, pid_kernel.position_step)}
        sim.run_until(0.5)
        for name, fn, dispatcher in zip(("propagate", "condition", "flow"), sim.estimator._kernels(),
                                        sim.estimator._dispatched):
            bound[name] = (fn, dispatcher)
        assert not [name for name, (fn, dispatcher) in bound.items() if fn is dispatcher]
    finally:
        sim.close()


def test_the_filters_new_arrays_are_checked_before_the_compiled_entries():
    """filterpy's x and P are assigned anew by a reset or the Python reference path: an array of a layout the
    compiled entries were not made for (here a Fortran-order P) goes to numba's dispatchers, the same values
    then give the same estimates and covariance as the entries, and a C-order array goes back to them."""
    from gatenav.config import load_config
    from gatenav.sitl.simulator import Simulation

    cfg = load_config(None, {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.render": False})
    a, b = Simulation(cfg), Simulation(cfg)
    try:
        for sim in (a, b):
            sim.run_until(0.5)
        est = b.estimator
        assert est._kernels() is est._direct_k
        est._ekf.P = np.asfortranarray(est._ekf.P)
        assert est._kernels() is est._dispatched
        for sim in (a, b):
            sim.run_until(1.0)
        ea, eb = a.estimate(), b.estimate()
        assert ea == eb and np.array_equal(a.estimator._ekf.P, b.estimator._ekf.P)
        est._ekf.P = np.ascontiguousarray(est._ekf.P)
        assert est._kernels() is est._direct_k
    finally:
        a.close()
        b.close()
