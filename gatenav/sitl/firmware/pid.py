"""The firmware's PID object (``pid.c``), in plain float arithmetic.

Differences from a textbook PID, kept because the firmware has them: the
integral is clamped to ``i_limit`` (in error-seconds), the output to
``output_limit`` (0 = none), and the D term acts on the measurement so a
setpoint step does not kick. ``kff`` is the firmware's feed-forward on the
setpoint (``outFF = kff * desired``; 0 in every default of
``platform_defaults_cf2.h``).

The gains are plain attributes that the loop reads on every update, so a
parameter write (``pid_rate.roll_kp`` through cflib) changes the running
controller on its next step, as writing the firmware's ``pidRollRate.kp``
does. The last update's terms stay readable for the log table
(``pid_rate.roll_outP`` ..., ``posCtl.targetX`` = ``desired``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .config import PidGains

if TYPE_CHECKING:
    from .log_table import LogVariable
    from .parameters import Parameter


class Pid:
    __slots__ = ("kp", "ki", "kd", "kff", "i_limit", "output_limit", "dt", "integ", "prev_measured", "_primed",
                 "wrap_deg", "desired", "out_p", "out_i", "out_d", "out_ff")

    def __init__(self, gains: PidGains, dt: float, output_limit: float = 0.0, wrap_deg: bool = False) -> None:
        self.kp = gains.kp
        self.ki = gains.ki
        self.kd = gains.kd
        self.kff = 0.0  # pid.c: PID_*_KFF are 0 in platform_defaults_cf2.h
        self.i_limit = gains.i_limit
        self.output_limit = output_limit
        self.dt = dt
        self.wrap_deg = wrap_deg  # yaw: the error wraps to +-180 deg
        self.reset()

    def reset(self) -> None:
        self.integ = 0.0
        self.prev_measured = 0.0
        self._primed = False
        self.desired = self.out_p = self.out_i = self.out_d = self.out_ff = 0.0

    def update(self, desired: float, measured: float) -> float:
        # the operations and their order are those of the gain-only version: the default flight stays
        # bit for bit the same; the terms are only remembered for the log table
        self.desired = desired
        error = desired - measured
        if self.wrap_deg:
            error = (error + 180.0) % 360.0 - 180.0
        out = self.out_p = self.kp * error
        if self.kd:
            if self._primed:
                delta = measured - self.prev_measured
                if self.wrap_deg:
                    delta = (delta + 180.0) % 360.0 - 180.0
                d = self.kd * delta / self.dt
                self.out_d = -d
                out -= d
        self.prev_measured = measured
        self._primed = True
        if self.ki:
            integ = self.integ + error * self.dt
            lim = self.i_limit
            if lim:
                integ = lim if integ > lim else (-lim if integ < -lim else integ)
            self.integ = integ
            i = self.out_i = self.ki * integ
            out += i
        if self.kff:
            ff = self.out_ff = self.kff * desired
            out += ff
        lim = self.output_limit
        if lim:
            out = lim if out > lim else (-lim if out < -lim else out)
        return out

    # ------------------------------------------------------------------ the firmware's tables
    def gain_parameters(self, group: str, names: tuple[str, str, str, str], doc: str = "") -> list[Parameter]:
        """``kp, ki, kd, kff`` as the firmware's ``PARAM_FLOAT | PARAM_PERSISTENT`` entries named ``names``
        in ``group`` (``pid_rate``/``roll_kp``...), writing this object's live gains."""
        from .parameters import Parameter

        def entry(attr: str, name: str) -> Parameter:
            return Parameter(group, name, "float", lambda: getattr(self, attr),
                             lambda v: setattr(self, attr, float(v)), doc)

        return [entry(a, n) for a, n in zip(("kp", "ki", "kd", "kff"), names)]

    def output_log_variables(self, group: str, names: tuple[str, str, str, str], sign: float = 1.0) -> list[LogVariable]:
        """The last update's P, I, D and FF terms (``outP``...) as float log variables; ``sign`` -1 for a
        loop whose firmware twin runs on the negated (legacy nose-up) pitch."""
        from .log_table import LogVariable

        return [LogVariable(group, n, "float", (lambda a=a: sign * getattr(self, a)))
                for a, n in zip(("out_p", "out_i", "out_d", "out_ff"), names)]
