"""The mission contract: everything the runner asks of a mission, and nothing more.

The runner (``mission/runner``) drives a mission only through :class:`Mission`: each control tick
it calls ``step`` and sends the setpoint, on a crash it calls ``abort``, and it stops once ``done``.
Around that loop it asks the named hooks below, whose defaults suit a mission that has nothing
more to say; a mission overrides the ones it needs:

=========================  ===========================================  ========================
hook                       what the runner does with it                 default
=========================  ===========================================  ========================
``log_columns``            the flight log's columns after the vehicle's  ``VISION_LOG_COLUMNS``
``log_values()``           this tick's values for ``log_columns``        NaN for each
``summary_fields(s, r)``   added to the summary (after the runner's)     none
``latest_detection()``     drawn on the onboard GIF's frames             None (no detection)
``flies_gates``            the progress line counts the gates passed     False
=========================  ===========================================  ========================

Most missions subclass :class:`~gatenav.mission.phases.PhaseMachine`, which implements the state
(``phase``, ``history``, ``done``, ``outcome``), ``abort`` and the take-off and landing profiles;
a new one is registered under its ``mission.kind`` in ``mission/registry.py``.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from gatenav.hal.types import Setpoint, StateEstimate

if TYPE_CHECKING:
    from gatenav.hal.aideck.gate_protocol import GateDetection

# What a vision mission saw and decided each tick. Every shipped mission's log carries them (NaN
# where it saw nothing, as the scripted flight), so any log reads in the same tools.
# gate_fix_x/y: where the gate mission last saw its gate whole (estimate frame; NaN: not now), which its
# back-off and its turn towards a partly seen gate steer by
VISION_LOG_COLUMNS = ("det_age_s", "det_visible", "ibvs_error_px", "ibvs_vx", "ibvs_vy", "ibvs_vz",
                      "ibvs_yaw_rate_dps", "gate_fix_x", "gate_fix_y")


@dataclass
class Phase:
    name: str
    start: float  # mission time it was entered, s


class Mission(abc.ABC):
    """A mission as the runner sees it: the state it reads, the two calls it makes, the hooks it asks."""

    phase: Phase  # the current phase
    history: list[Phase]  # the phases before it, oldest first
    done: bool  # the runner stops calling step once this is True
    # "running", then "landed", "aborted: <why>", or "link lost: ..." (a landing flown blind, not seen to end)
    outcome: str

    log_columns: ClassVar[tuple[str, ...]] = VISION_LOG_COLUMNS
    flies_gates: ClassVar[bool] = False

    @abc.abstractmethod
    def step(self, t: float, est: StateEstimate, dt: float) -> Setpoint | None:
        """The setpoint for this control tick at mission time ``t`` (None: send nothing)."""

    @abc.abstractmethod
    def abort(self, t: float, why: str) -> Setpoint:
        """End the mission now (``done``, outcome ``aborted: why``); returns the setpoint that stops the motors."""

    def log_values(self) -> tuple[float, ...]:
        """This tick's values for ``log_columns``, in their order (asked after ``step``)."""
        return (math.nan,) * len(self.log_columns)

    def summary_fields(self, summary: dict, report: dict) -> dict:
        """The mission's own figures for the flight summary, given the runner's figures so far
        (``summary``: outcome, crashed, gates_passed where the backend judges gates, ...) and the
        backend's report (``report``)."""
        return {}

    def latest_detection(self) -> GateDetection | None:
        """The newest gate detection the mission has, drawn on the onboard GIF (None: nothing to draw)."""
        return None
