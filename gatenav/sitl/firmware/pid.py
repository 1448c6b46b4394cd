"""The firmware's PID object (``pid.c``), in plain float arithmetic.

Differences from a textbook PID, kept because the firmware has them: the
integral is clamped to ``i_limit`` (in error-seconds), the output to
``output_limit`` (0 = none), and the D term acts on the measurement so a
setpoint step does not kick.
"""

from __future__ import annotations

from .config import PidGains


class Pid:
    __slots__ = ("kp", "ki", "kd", "i_limit", "output_limit", "dt", "integ", "prev_measured", "_primed", "wrap_deg")

    def __init__(self, gains: PidGains, dt: float, output_limit: float = 0.0, wrap_deg: bool = False) -> None:
        self.kp = gains.kp
        self.ki = gains.ki
        self.kd = gains.kd
        self.i_limit = gains.i_limit
        self.output_limit = output_limit
        self.dt = dt
        self.wrap_deg = wrap_deg  # yaw: the error wraps to +-180 deg
        self.reset()

    def reset(self) -> None:
        self.integ = 0.0
        self.prev_measured = 0.0
        self._primed = False

    def update(self, desired: float, measured: float) -> float:
        error = desired - measured
        if self.wrap_deg:
            error = (error + 180.0) % 360.0 - 180.0
        out = self.kp * error
        if self.kd:
            if self._primed:
                delta = measured - self.prev_measured
                if self.wrap_deg:
                    delta = (delta + 180.0) % 360.0 - 180.0
                out -= self.kd * delta / self.dt
        self.prev_measured = measured
        self._primed = True
        if self.ki:
            integ = self.integ + error * self.dt
            lim = self.i_limit
            if lim:
                integ = lim if integ > lim else (-lim if integ < -lim else integ)
            self.integ = integ
            out += self.ki * integ
        lim = self.output_limit
        if lim:
            out = lim if out > lim else (-lim if out < -lim else out)
        return out
