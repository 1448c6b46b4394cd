"""The Crazyflie 2.1 + AI-deck + Flow-deck as one rigid body with four motors.

Forces are computed here in plain floats and handed to PyBullet as one force
and one torque per step (world frame), which is both cheaper and clearer
than four per-motor calls. Each physical effect is its own small method, as
in gym-pybullet-drones' ``BaseAviary``, so it can be read and switched off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pybullet as p

from gatenav.sitl.config import VehicleConfig
from gatenav.hal.geometry import GRAVITY, to_world  # noqa: F401 (GRAVITY re-exported)

_RPM_TO_RAD_S = 2.0 * math.pi / 60.0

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

    # body-frame motor positions, unit arm: M1 front-right, M2 back-right, M3 back-left, M4 front-left
    _MOTOR_XY = ((1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0), (1.0, 1.0))
    # reaction torque sign on the body: M1/M3 spin CCW (torque -z on the body), M2/M4 CW
    _YAW_SIGN = (-1.0, 1.0, -1.0, 1.0)

    def __init__(self, cfg: VehicleConfig, client: int, dt: float) -> None:
        self.cfg = cfg
        self.params = vehicle_params(cfg)
        self.client = client
        self.dt = dt
        self.rpm = [0.0, 0.0, 0.0, 0.0]
        self._alpha = 1.0 - math.exp(-dt / cfg.motor_time_constant_s)  # exact first-order step
        # the config's numbers as plain attributes, read on every tick (the config is frozen)
        self._pwm_scale, self._pwm_const = cfg.pwm2rpm_scale, cfg.pwm2rpm_const
        self._kf, self._km = cfg.kf, cfg.km
        self._ge = (cfg.ground_effect_h_clip_m, cfg.ground_effect_coeff, cfg.prop_radius_m)
        self._drag = (cfg.drag_coeff_xy, cfg.drag_coeff_z)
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
        if pwm <= 0:
            return 0.0
        return self._pwm_scale * pwm + self._pwm_const

    def step_motors(self, pwm: tuple[int, int, int, int]) -> None:
        a = self._alpha
        rpm = self.rpm
        for i in range(4):
            rpm[i] += a * (self.pwm_to_rpm(pwm[i]) - rpm[i])

    # ------------------------------------------------------------------ effects
    def thrusts(self, R: tuple, z: float) -> list[float]:
        kf = self._kf
        r0, r1, r2, r3 = self.rpm
        f = [kf * r0 * r0, kf * r1 * r1, kf * r2 * r2, kf * r3 * r3]
        if self.cfg.ground_effect:
            self._ground_effect(f, R, z)
        return f

    def _ground_effect(self, f: list[float], R: tuple, z: float) -> None:
        """Extra thrust near the floor (BaseAviary._groundEffect, Shi et al. 2019)."""
        if R[8] < 0.5:  # more than 60 deg tilted: the model does not apply
            return
        clip, coeff, radius = self._ge
        arm = self.params.arm_xy
        # prop height: z + row 3 of R times the motor's offset (+-arm, +-arm); _MOTOR_XY's entries are
        # +-1, so mx * (R[6] * arm) is R[6] * mx * arm to the bit, with the products taken once
        a6 = R[6] * arm
        a7 = R[7] * arm
        for i, (mx, my) in enumerate(self._MOTOR_XY):
            h = max(z + mx * a6 + my * a7, clip)
            f[i] *= 1.0 + coeff * (radius / (4.0 * h)) ** 2

    def _drag_body(self, v_body: tuple[float, float, float]) -> tuple[float, float, float]:
        """Rotor drag, proportional to total prop speed and body velocity (BaseAviary._drag)."""
        rpm = self.rpm
        w = _RPM_TO_RAD_S * (rpm[0] + rpm[1] + rpm[2] + rpm[3])
        cxy, cz = self._drag
        return (-cxy * w * v_body[0], -cxy * w * v_body[1], -cz * w * v_body[2])

    def wrench_body(self, R: tuple, z: float, v_body: tuple[float, float, float]):
        """Total force and torque in the body frame."""
        f = self.thrusts(R, z)
        arm = self.params.arm_xy
        tx = arm * (-f[0] - f[1] + f[2] + f[3])
        ty = arm * (-f[0] + f[1] + f[2] - f[3])
        km = self._km
        rpm = self.rpm
        tz = km * (-rpm[0] * rpm[0] + rpm[1] * rpm[1] - rpm[2] * rpm[2] + rpm[3] * rpm[3])
        fz = f[0] + f[1] + f[2] + f[3]
        if self.cfg.drag:
            dx, dy, dz = self._drag_body(v_body)
        else:
            dx = dy = dz = 0.0
        return (dx, dy, fz + dz), (tx, ty, tz)

    def apply(self, pos, R: tuple, v_body) -> None:
        """Compute the wrench and hand it to PyBullet for the next step."""
        (fx, fy, fz), (tx, ty, tz) = self.wrench_body(R, pos[2], v_body)
        force = to_world(R, (fx, fy, fz))
        torque = to_world(R, (tx, ty, tz))
        c = self.client
        p.applyExternalForce(self.body, -1, force, pos, p.WORLD_FRAME, physicsClientId=c)
        p.applyExternalTorque(self.body, -1, torque, p.WORLD_FRAME, physicsClientId=c)
