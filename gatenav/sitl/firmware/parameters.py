"""The simulated firmware's parameters: one table that every wire protocol serves.

The Crazyflie firmware declares its parameters with ``PARAM_GROUP_START`` /
``PARAM_ADD`` (group, name, C type, read-only flag) next to the variable they
expose; writing one changes the variable the firmware runs on. This table is
that, for the SITL: each :class:`Parameter` reads and writes the live object
it names (a PID gain inside the cascade, the commander's watchdog, the
supervisor's arming), so a write through CRTP (cflib, cfclient) or through the
MAVLink parameter protocol (under PX4's names, mapped onto these entries)
changes the flight the same way.

Values are floats on this side; :meth:`ParameterTable.set` coerces them to the
parameter's C type (integers rounded and range-checked, as the firmware's
``paramSet`` truncates to the variable's width) and returns the value now held.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterator

# C types the firmware's param/log tables use, with their value ranges (param.h / log.h)
C_TYPE_RANGE: dict[str, tuple[float, float] | None] = {
    "uint8_t": (0, 255), "uint16_t": (0, 65535), "uint32_t": (0, 2**32 - 1),
    "int8_t": (-128, 127), "int16_t": (-32768, 32767), "int32_t": (-(2**31), 2**31 - 1),
    "float": None,
}


class ParameterError(ValueError):
    """A parameter write the firmware would refuse: unknown name, read-only, or a value out of its type."""


@dataclass
class Parameter:
    """One firmware parameter: ``group.name``, its C type, and how to read and write what it names."""

    group: str
    name: str
    ctype: str
    get: Callable[[], float]
    set: Callable[[float], None] | None = None  # None: read-only (PARAM_RONLY)
    doc: str = ""

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"

    @property
    def read_only(self) -> bool:
        return self.set is None

    def coerce(self, value: float) -> float:
        """``value`` as this parameter's C type holds it; ParameterError if it cannot."""
        v = float(value)
        if not math.isfinite(v):
            raise ParameterError(f"{self.full_name}: {value!r} is not a finite number")
        rng = C_TYPE_RANGE[self.ctype]
        if rng is None:
            return v
        iv = int(round(v))
        if not rng[0] <= iv <= rng[1]:
            raise ParameterError(f"{self.full_name}: {value!r} is outside {self.ctype} ({rng[0]}..{rng[1]})")
        return float(iv)


class ParameterTable:
    """The firmware's parameters in TOC order, looked up by ``group.name``."""

    def __init__(self, params: list[Parameter] | None = None) -> None:
        self._params: list[Parameter] = []
        self._by_name: dict[str, Parameter] = {}
        self.writes = 0
        for p in params or []:
            self.add(p)

    def add(self, param: Parameter) -> Parameter:
        if param.ctype not in C_TYPE_RANGE:
            raise ValueError(f"{param.full_name}: unknown C type {param.ctype!r}")
        if param.full_name in self._by_name:
            raise ValueError(f"parameter {param.full_name} declared twice")
        self._params.append(param)
        self._by_name[param.full_name] = param
        return param

    def __iter__(self) -> Iterator[Parameter]:
        return iter(self._params)

    def __len__(self) -> int:
        return len(self._params)

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str) -> Parameter:
        try:
            return self._by_name[name]
        except KeyError:
            raise ParameterError(f"no parameter {name!r}") from None

    def index(self, name: str) -> int:
        return self._params.index(self[name])

    def at(self, index: int) -> Parameter:
        return self._params[index]

    def get(self, name: str) -> float:
        return float(self[name].get())

    def set(self, name: str, value: float) -> float:
        """Write ``value`` (coerced to the C type); returns the value the parameter holds afterwards."""
        p = self[name]
        if p.set is None:
            raise ParameterError(f"{name} is read-only")
        p.set(p.coerce(value))
        self.writes += 1
        return float(p.get())
