"""SIGINT and SIGTERM during a run: the flight stops at the next control tick and its run folder
is still written.

:class:`StopSignals` holds the two handlers for the length of a run and puts the previous ones
back afterwards (tests call ``run_mission`` in-process). What a signal does depends on where the
run is:

* ``setup`` (building the backend and the mission): nothing has flown, so it raises
  :class:`Interrupted` at once and nothing is written;
* ``flying``: it is noted; the control loop reads :meth:`StopSignals.reason` every tick, stops
  the mission (``runner.run.fly``) and the runner writes the run folder with
  ``outcome: interrupted``;
* ``finishing`` (the summary and the run folder are being written): a further signal only says
  that the run folder is still being written, so a second Ctrl-C leaves no half-written folder
  and no traceback (SIGKILL still abandons it).

The exit codes follow the shell's 128 + signal number: 130 for SIGINT, 143 for SIGTERM.
Handlers can only be set from the main thread; elsewhere (a run in a worker thread) the signals
keep their previous handling.
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import TextIO

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def exit_code(signal_name: str) -> int:
    """The shell's code for a process ended by ``signal_name``: 128 + its number (SIGINT 130, SIGTERM 143)."""
    return 128 + int(signal.Signals[signal_name])


class Interrupted(KeyboardInterrupt):
    """A stop signal before take-off: nothing flew and nothing was written.

    A ``KeyboardInterrupt`` (SIGTERM's too): no ``except Exception`` in the setup code may turn it
    into an internal error, and whatever cleans up after a Ctrl-C cleans up after it."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(f"{signal_name} before take-off: nothing flown, nothing written")
        self.signal_name = signal_name
        self.exit_code = exit_code(signal_name)


class StopSignals:
    """SIGINT / SIGTERM handlers for one run (a context manager); ``stage`` is set by the runner."""

    def __init__(self, err: TextIO | None = None) -> None:
        self.err = err
        self.stage = "setup"  # setup -> flying -> finishing
        self.signal_name: str | None = None  # the signal that stopped the flight
        self.late: list[str] = []  # signals that came while finishing
        self._previous: dict[int, object] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for s in STOP_SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous.clear()

    def reason(self) -> str | None:
        """Why the flight must stop now (``interrupted by SIGINT``), or None."""
        return None if self.signal_name is None else f"interrupted by {self.signal_name}"

    def _say(self, text: str) -> None:
        err = self.err if self.err is not None else sys.stderr
        try:
            print(f"gatenav: {text}", file=err, flush=True)
        except (OSError, ValueError, RuntimeError):  # a closed or broken stderr, or one the interrupted
            # code was writing to (a reentrant write), must not turn a stop into a traceback
            pass

    def _handle(self, signum: int, frame) -> None:
        name = signal.Signals(signum).name
        if self.stage == "setup":
            self.signal_name = name
            raise Interrupted(name)
        if self.stage == "flying" and self.signal_name is None:
            self.signal_name = name
            self._say(f"{name}: stopping the flight; writing the run folder")
            return
        self.late.append(name)
        self._say(f"{name}: still writing the run folder, one moment (SIGKILL abandons it)")
