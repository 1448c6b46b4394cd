"""The firmware's PID object (``pid.c``): a view on one row of a PID bank, the arithmetic in ``pid_kernel``.

Differences from a textbook PID, kept because the firmware has them: the
integral is clamped to ``i_limit`` (in error-seconds), the output to
``output_limit`` (0 = none), and the D term acts on the measurement so a
setpoint step does not kick. ``kff`` is the firmware's feed-forward on the
setpoint (``outFF = kff * desired``; 0 in every default of
``platform_defaults_cf2.h``).

The gains are the bank's columns, which the loop reads on every update, so a
parameter write (``pid_rate.roll_kp`` through cflib) changes the running
controller on its next step, as writing the firmware's ``pidRollRate.kp``
does. The last update's terms stay readable for the log table
(``pid_rate.roll_outP`` ..., ``posCtl.targetX`` = ``desired``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import pid_kernel
from .config import PidGains

_pid_update = pid_kernel.pid_update

if TYPE_CHECKING:
    from .log_table import LogVariable
    from .parameters import Parameter


def _column(k: int, doc: str) -> property:
    def get(self) -> float:
        return float(self._bank[self._i, k])

    def put(self, v: float) -> None:
        self._bank[self._i, k] = v

    return property(get, put, doc=doc)


class Pid:
    """One row of a PID bank (``pid_kernel``'s layout): the cascade's loops share one array, which its
    compiled attitude step updates in place; a standalone Pid owns a bank of one row."""

    __slots__ = ("_bank", "_i")

    def __init__(self, gains: PidGains, dt: float, output_limit: float = 0.0, wrap_deg: bool = False,
                 bank: np.ndarray | None = None, row: int = 0) -> None:
        self._bank = pid_kernel.new_bank(1) if bank is None else bank
        self._i = 0 if bank is None else row
        self.kp = gains.kp
        self.ki = gains.ki
        self.kd = gains.kd
        self.kff = 0.0  # pid.c: PID_*_KFF are 0 in platform_defaults_cf2.h
        self.i_limit = gains.i_limit
        self.output_limit = output_limit
        self.dt = dt
        self._bank[self._i, pid_kernel.WRAP] = 1.0 if wrap_deg else 0.0  # yaw: the error wraps to +-180 deg
        self.reset()

    kp = _column(pid_kernel.KP, "proportional gain")
    ki = _column(pid_kernel.KI, "integral gain")
    kd = _column(pid_kernel.KD, "derivative gain (on the measurement)")
    kff = _column(pid_kernel.KFF, "feed-forward gain on the setpoint")
    i_limit = _column(pid_kernel.I_LIMIT, "integral clamp, error-seconds (0: none)")
    output_limit = _column(pid_kernel.OUT_LIMIT, "output clamp (0: none)")
    dt = _column(pid_kernel.DT, "s")
    integ = _column(pid_kernel.INTEG, "the integral, error-seconds")
    prev_measured = _column(pid_kernel.PREV, "the last measurement")
    desired = _column(pid_kernel.DESIRED, "the last setpoint")
    out_p = _column(pid_kernel.OUT_P, "the last P term")
    out_i = _column(pid_kernel.OUT_I, "the last I term")
    out_d = _column(pid_kernel.OUT_D, "the last D term")
    out_ff = _column(pid_kernel.OUT_FF, "the last FF term")

    @property
    def wrap_deg(self) -> bool:
        return bool(self._bank[self._i, pid_kernel.WRAP])

    def reset(self) -> None:
        self._bank[self._i, pid_kernel.INTEG:] = 0.0

    def update(self, desired: float, measured: float) -> float:
        return _pid_update(self._bank, self._i, float(desired), float(measured))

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
