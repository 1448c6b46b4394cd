"""The simulated firmware's log variables: one table that the CRTP log service (cflib, cfclient) reads.

The firmware declares log variables with ``LOG_GROUP_START`` / ``LOG_ADD`` (group, name, C type)
next to the variable; cflib fetches the table of contents and asks for blocks of them. Here each
:class:`LogVariable` is a getter on the live object it names, in the firmware's units and signs
(``stateEstimate.pitch`` nose-up positive, ``acc.*`` in g, ``gyro.*`` in deg/s). Modules declare
their own variables (a ``log_variables()`` method next to the state they expose), and the
simulation collects them into one :class:`LogTable`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator

from .parameters import C_TYPE_RANGE


@dataclass
class LogVariable:
    group: str
    name: str
    ctype: str
    get: Callable[[], float]
    doc: str = ""

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"


class LogTable:
    """Log variables in TOC order, looked up by ``group.name``."""

    def __init__(self, variables: list[LogVariable] | None = None) -> None:
        self._vars: list[LogVariable] = []
        self._by_name: dict[str, LogVariable] = {}
        for v in variables or []:
            self.add(v)

    def add(self, var: LogVariable) -> LogVariable:
        if var.ctype not in C_TYPE_RANGE:
            raise ValueError(f"{var.full_name}: unknown C type {var.ctype!r}")
        if var.full_name in self._by_name:
            raise ValueError(f"log variable {var.full_name} declared twice")
        self._vars.append(var)
        self._by_name[var.full_name] = var
        return var

    def __iter__(self) -> Iterator[LogVariable]:
        return iter(self._vars)

    def __len__(self) -> int:
        return len(self._vars)

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str) -> LogVariable:
        return self._by_name[name]

    def at(self, index: int) -> LogVariable:
        return self._vars[index]

    def value(self, index: int) -> float:
        return float(self._vars[index].get())
