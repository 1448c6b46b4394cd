"""The Crazyflie 2.1 + AI-deck + Flow-deck as one rigid body with four motors.

Forces are computed in ``vehicle_kernel`` (compiled) and handed to PyBullet as
one force and one torque per step (world frame), which is both cheaper and
clearer than four per-motor calls. Each physical effect is its own small
function there, as in gym-pybullet-drones' ``BaseAviary``, and its own config
switch (``ground_effect``, ``drag``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from gatenav.sitl.config import VehicleConfig
from gatenav.hal.geometry import GRAVITY  # noqa: F401 (re-exported)

from . import kernels, vehicle_kernel

_step_motors = vehicle_kernel.step_motors
_wrench_world = vehicle_kernel.wrench_world
_actuate_tuples = vehicle_kernel.actuate_tuples
_NO_BATTERY = np.zeros(0)

# Deck placement used for the inertia budget (Bitcraze mechanical drawings, rounded): the AI-deck
# sits ~15 mm above the frame centre, the Flow-deck ~10 mm below; both ~30 x 30 mm boards.
_AIDECK_Z_M = 0.015
_FLOWDECK_Z_M = -0.010
_DECK_SIDE_M = 0.030


@dataclass(frozen=True)
class VehicleParams:
    mass: float
    inertia: tuple[float, float, float]
    arm_xy: float  # motor offset along body x and y (X configuration)
    hover_rpm: float
    hover_pwm: float
    max_thrust_n: float  # all four motors at full PWM


def vehicle_params(cfg: VehicleConfig) -> VehicleParams:
    mass = cfg.bare_mass_kg + cfg.aideck_mass_kg + cfg.flowdeck_mass_kg
    ixx, iyy, izz = cfg.bare_inertia_kgm2
    # each deck as a thin square plate offset along z (parallel-axis theorem)
    for m, z in ((cfg.aideck_mass_kg, _AIDECK_Z_M), (cfg.flowdeck_mass_kg, _FLOWDECK_Z_M)):
        plate = m * _DECK_SIDE_M**2 / 12.0
        ixx += plate + m * z * z
        iyy += plate + m * z * z
        izz += 2.0 * plate
    hover_rpm = math.sqrt(mass * GRAVITY / 4.0 / cfg.kf)
    hover_pwm = (hover_rpm - cfg.pwm2rpm_const) / cfg.pwm2rpm_scale
    max_rpm = cfg.pwm2rpm_scale * 65535 + cfg.pwm2rpm_const
    return VehicleParams(
        mass=mass,
        inertia=(ixx, iyy, izz),
        arm_xy=cfg.arm_length_m / math.sqrt(2.0),
        hover_rpm=hover_rpm,
        hover_pwm=hover_pwm,
        max_thrust_n=4.0 * cfg.kf * max_rpm**2,
    )


class Vehicle:
    """Motor dynamics and the wrench they produce; owns the PyBullet body."""

    # motors (vehicle_kernel): M1 front-right, M2 back-right, M3 back-left, M4 front-left; M1/M3 spin CCW
    # (reaction torque -z on the body), M2/M4 CW

    def __init__(self, cfg: VehicleConfig, client: int, dt: float) -> None:
        self.cfg = cfg
        self.params = vehicle_params(cfg)
        self.client = client
        self.dt = dt
        self.rpm = np.zeros(4)  # updated in place by vehicle_kernel.step_motors
        K = vehicle_kernel
        prm = self._prm = np.zeros(K.N_PRM)  # the config's numbers, as the kernels read them
        prm[K.ALPHA] = 1.0 - math.exp(-dt / cfg.motor_time_constant_s)  # exact first-order step
        prm[K.PWM_SCALE], prm[K.PWM_CONST] = cfg.pwm2rpm_scale, cfg.pwm2rpm_const
        prm[K.KF], prm[K.KM], prm[K.ARM] = cfg.kf, cfg.km, self.params.arm_xy
        prm[K.GE_ON] = 1.0 if cfg.ground_effect else 0.0
        prm[K.GE_CLIP], prm[K.GE_COEFF], prm[K.PROP_RADIUS] = (cfg.ground_effect_h_clip_m, cfg.ground_effect_coeff,
                                                               cfg.prop_radius_m)
        prm[K.DRAG_ON] = 1.0 if cfg.drag else 0.0
        prm[K.DRAG_XY], prm[K.DRAG_Z] = cfg.drag_coeff_xy, cfg.drag_coeff_z
        K.warm_up()
        # the 500 Hz call's types: int PWMs (the cascade's and the motor override's), the battery's draw or none,
        # PyBullet's float tuples
        self._actuate = kernels.direct(_actuate_tuples, prm, self.rpm, (0, 0, 0, 0), _NO_BATTERY, float(dt), (0.0,) * 9,
                                       (0.0,) * 3, (0.0,) * 3)
        half = [s / 2.0 for s in cfg.collision_box_m]
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.1, 0.1, 0.1, 1], physicsClientId=client)
        self.body = p.createMultiBody(
            baseMass=self.params.mass,
            baseCollisionShapeIndex=shape,
            baseVisualShapeIndex=visual,
            basePosition=[0, 0, half[2]],
            physicsClientId=client,
        )
        # PyBullet damps every body by default (0.04); a drone's damping is its drag model.
        p.changeDynamics(
            self.body, -1,
            localInertiaDiagonal=list(self.params.inertia),
            linearDamping=0.0, angularDamping=0.0,
            lateralFriction=0.8, restitution=0.0,
            # without friction anchors a box resting on the floor creeps and turns (~0.06 deg/s),
            # which the start-up gyro calibration would then learn as a bias
            frictionAnchor=1,
            physicsClientId=client,
        )
        self.half_height = half[2]

    def rest_height(self) -> float:
        """Centre-of-mass height when sitting on the floor."""
        return self.half_height

    # ------------------------------------------------------------------ motors
    def pwm_to_rpm(self, pwm: float) -> float:
        return vehicle_kernel.pwm_to_rpm(self._prm, float(pwm))

    def step_motors(self, pwm: tuple[int, int, int, int]) -> None:
        _step_motors(self._prm, self.rpm, pwm[0], pwm[1], pwm[2], pwm[3])

    # ------------------------------------------------------------------ effects (vehicle_kernel's model)
    def thrusts(self, R: tuple, z: float) -> list[float]:
        """Each motor's thrust, N, ground effect included."""
        return list(vehicle_kernel.thrusts(self._prm, self.rpm, tuple(R), float(z)))

    def wrench_body(self, R: tuple, z: float, v_body: tuple[float, float, float]):
        """Total force and torque in the body frame."""
        fx, fy, fz, tx, ty, tz = vehicle_kernel.wrench_body(self._prm, self.rpm, tuple(R), float(z),
                                                            float(v_body[0]), float(v_body[1]), float(v_body[2]))
        return (fx, fy, fz), (tx, ty, tz)

    def actuate(self, pwm, pos, R: tuple, v_body, draw: np.ndarray = _NO_BATTERY) -> None:
        """One tick's :meth:`step_motors`, the battery's draw (``draw``: ``BatteryModel.draw``) and
        :meth:`apply`, in one compiled call."""
        force, torque = self._actuate(self._prm, self.rpm, pwm, draw, self.dt, R, pos, v_body)
        c = self.client  # positional, as Simulation._read_state's calls
        p.applyExternalForce(self.body, -1, force, pos, p.WORLD_FRAME, c)
        p.applyExternalTorque(self.body, -1, torque, p.WORLD_FRAME, c)

    def apply(self, pos, R: tuple, v_body) -> None:
        """Compute the wrench and hand it to PyBullet for the next step."""
        force, torque = _wrench_world(self._prm, self.rpm, R, pos[2], v_body[0], v_body[1], v_body[2])
        c = self.client
        p.applyExternalForce(self.body, -1, force, pos, p.WORLD_FRAME, physicsClientId=c)
        p.applyExternalTorque(self.body, -1, torque, p.WORLD_FRAME, physicsClientId=c)
