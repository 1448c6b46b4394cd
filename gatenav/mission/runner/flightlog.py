"""One row per control tick, the CSV it is streamed to, and the summary figures computed from it.

Plots and summaries are made from logs, never from live state. A row is the
vehicle's columns (``VEHICLE_COLUMNS``: estimate, truth, setpoint) and then
the mission's own (its ``log_columns``; by default the vision columns, NaN
when it saw nothing). Ground truth columns are NaN when the backend has no
truth source.

The log goes to disk as it is flown (:meth:`FlightLog.stream_to`): the header
at once, then the rows, flushed every ``FLUSH_EVERY_S`` of vehicle time and at
the end, each flush one ``write`` of whole rows, so a killed process leaves
every row up to its last flush. The rows are also kept in memory for the
summary and the plot; the runner's mission time limit bounds them (600 s:
60,000 rows at 100 Hz, ~1.2 kB each as Python objects, ~70 MB). ``write_csv``
and the stream format rows the same way (:class:`RowFormatter`: CSV as
``csv.writer`` writes it, ``\r\n``, floats with 9 significant digits), so the
streamed file is byte-identical to one written after the flight.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gatenav.hal.types import Setpoint, StateEstimate, TruthState
from gatenav.mission.base import VISION_LOG_COLUMNS

VEHICLE_COLUMNS = (
    "t", "phase",
    "est_x", "est_y", "est_z", "est_vx", "est_vy", "est_vz", "est_roll", "est_pitch", "est_yaw",
    "true_x", "true_y", "true_z", "true_vx", "true_vy", "true_vz", "true_roll", "true_pitch", "true_yaw",
    "sp_kind", "sp_vx", "sp_vy", "sp_z", "sp_yaw_rate_dps",
)
# phases whose commanded height is meant to be held (the height figure is taken over these)
LEVEL_PHASES = ("hover", "hold", "navigate", "traverse", "turn", "search", "back_off")

# hover figures skip this long after entering a hover segment (the transient of the manoeuvre before)
HOVER_SETTLE_S = 1.0

# a streamed log reaches the disk at least this often (vehicle time): a kill loses at most this much
FLUSH_EVERY_S = 1.0

# Floats are written with 9 significant digits (nm on a position, 1e-9 s on the clock: finer than any sensor the
# log records), not Python's shortest round-trip repr: repr's 17-digit decimals made a 34-column row 53 us, ~5 ms
# per simulated second at 100 Hz, 14 % of an oracle flight's instructions (docs/sitl.md, "The flight log's rows").
# The summary is computed from the rows in memory, at full precision.
FLOAT_FORMAT = "%.9g"
# csv.writer (QUOTE_MINIMAL) quotes a field holding one of these
_QUOTE_CHARS = frozenset(',"\r\n')
_SAFE_STRINGS_MAX = 4096  # strings remembered as needing no quotes (phase and setpoint names repeat)


class RowFormatter:
    """Rows -> CSV lines, the bytes ``csv.writer`` (default dialect) would write for the same fields with
    every float (and numpy float) given as ``FLOAT_FORMAT`` first.

    A row's field types pick a format string, made once per type signature (a flight's rows have one or
    two); a row whose strings need quotes, or a field of a type the fast path does not know, goes through
    ``csv.writer`` itself. ``tests/test_flightlog.py`` compares the two on random rows."""

    def __init__(self) -> None:
        self._formats: dict[tuple, tuple[str | None, tuple[int, ...]]] = {}
        self._safe: set[str] = set()
        self._buf = io.StringIO(newline="")
        self._csv = csv.writer(self._buf)

    def line(self, row) -> str:
        if type(row) is not tuple:
            row = tuple(row)
        key = tuple(map(type, row))
        entry = self._formats.get(key)
        if entry is None:
            entry = self._formats[key] = self._compile(key)
        fmt, strings = entry
        if fmt is not None:
            safe = self._safe
            for i in strings:
                s = row[i]
                if s not in safe:
                    if not _QUOTE_CHARS.isdisjoint(s):
                        return self.slow_line(row)
                    if len(safe) < _SAFE_STRINGS_MAX:
                        safe.add(s)
            return fmt % row
        return self.slow_line(row)

    def slow_line(self, row) -> str:
        """The reference: ``csv.writer`` on the row with its floats formatted first."""
        self._csv.writerow([FLOAT_FORMAT % v if isinstance(v, (float, np.floating)) else v for v in row])
        out = self._buf.getvalue()
        self._buf.seek(0)
        self._buf.truncate()
        return out

    @staticmethod
    def _compile(types: tuple) -> tuple[str | None, tuple[int, ...]]:
        if len(types) < 2:  # csv.writer quotes a row's only field when it is empty
            return None, ()
        parts, strings = [], []
        for i, t in enumerate(types):
            if issubclass(t, (float, np.floating)):
                parts.append(FLOAT_FORMAT)
            elif t is str:
                parts.append("%s")
                strings.append(i)
            elif t is int or (issubclass(t, np.integer) and not issubclass(t, np.bool_)):
                parts.append("%d")
            else:  # bools, None and anything else: csv.writer's own rules
                return None, ()
        return ",".join(parts) + "\r\n", tuple(strings)


class CsvStream:
    """CSV rows to one or more files, buffered in memory and written as whole rows.

    The files are opened unbuffered, so each :meth:`flush` is one ``write`` per file of complete
    lines: a process killed between flushes leaves the rows up to the last one and no cut line.
    With ``keep_going`` (a log written in flight) a file that fails (a full disk) is closed and its
    error kept in ``errors``, and the others go on: a flight is never stopped by its log. Without
    it the error is raised.
    """

    def __init__(self, paths: list[Path], columns: tuple[str, ...], flush_every_s: float = FLUSH_EVERY_S,
                 keep_going: bool = False) -> None:
        self._lines: list[str] = []
        self._format = RowFormatter()
        self.flush_every_s = flush_every_s
        self.keep_going = keep_going
        self.paths = list(paths)
        self.errors: dict[Path, str] = {}  # path -> why writing it stopped
        self._files: dict[Path, object] = {}
        try:
            for p in self.paths:
                self._files[p] = open(p, "wb", buffering=0)
        except BaseException:
            self.close()
            raise
        self._last_flush_t = -math.inf
        self._lines.append(self._format.slow_line(columns))
        self.flush()

    def write(self, row: tuple) -> None:
        self._lines.append(self._format.line(row))
        t = row[0]
        if not t - self._last_flush_t < self.flush_every_s:  # NaN time flushes too
            self.flush()
            self._last_flush_t = t

    def writerows(self, rows) -> None:
        line = self._format.line
        self._lines.extend(line(r) for r in rows)

    def flush(self) -> None:
        data = "".join(self._lines).encode("utf-8")
        self._lines.clear()
        for path, fh in list(self._files.items()):
            try:
                view = memoryview(data)
                while view:  # a regular file takes it in one write; a pipe may take less
                    n = fh.write(view)
                    view = view[n:]
            except OSError as err:
                if not self.keep_going:
                    raise
                self.errors[path] = err.strerror or str(err)
                del self._files[path]
                try:
                    fh.close()
                except OSError:
                    pass

    def close(self) -> None:
        try:
            if self._files:
                self.flush()
        finally:
            for fh in self._files.values():
                try:
                    fh.close()
                except OSError:
                    if not self.keep_going:
                        raise
            self._files = {}

    @property
    def closed(self) -> bool:
        return not self._files


@dataclass
class FlightLog:
    rows: list[tuple] = field(default_factory=list)
    mission_columns: tuple[str, ...] = VISION_LOG_COLUMNS  # the mission's log_columns
    stream: CsvStream | None = field(default=None, repr=False, compare=False)

    @property
    def columns(self) -> tuple[str, ...]:
        return VEHICLE_COLUMNS + self.mission_columns

    def stream_to(self, paths: list[str | Path], flush_every_s: float = FLUSH_EVERY_S) -> None:
        """From now on write every row to ``paths`` as well (the header and the rows so far at once);
        :meth:`close_stream` writes the rest. Opening raises ``OSError``; a later write error only
        stops that file (``stream.errors``)."""
        if self.stream is not None:
            raise ValueError("the flight log is already streamed")
        self.stream = CsvStream([Path(p) for p in paths], self.columns, flush_every_s, keep_going=True)
        if self.rows:
            self.stream.writerows(self.rows)
            self.stream.flush()

    def close_stream(self) -> None:
        if self.stream is not None:
            self.stream.close()

    def append(self, t: float, phase: str, est: StateEstimate, truth: TruthState | None, sp: Setpoint | None,
               extra: tuple | None = None) -> None:
        """One tick; ``extra`` holds the values of ``mission_columns`` (None: NaN for each)."""
        if extra is None:
            extra = (math.nan,) * len(self.mission_columns)
        elif len(extra) != len(self.mission_columns):
            raise ValueError(f"{len(extra)} mission values for the {len(self.mission_columns)} mission columns "
                             f"{self.mission_columns}")
        nan3 = (math.nan, math.nan, math.nan)
        tp, tv, ta = (truth.position, truth.velocity, truth.attitude) if truth is not None else (nan3, nan3, nan3)
        kind = type(sp).__name__ if sp is not None else ""
        spv = (
            getattr(sp, "vx", math.nan), getattr(sp, "vy", math.nan), getattr(sp, "z", math.nan),
            getattr(sp, "yaw_rate_dps", math.nan),
        ) if sp is not None else (math.nan,) * 4
        row = (t, phase, *est.position, *est.velocity, *est.attitude, *tp, *tv, *ta, kind, *spv, *extra)
        self.rows.append(row)
        if self.stream is not None:
            self.stream.write(row)

    def column(self, name: str) -> np.ndarray:
        i = self.columns.index(name)
        return np.array([r[i] for r in self.rows])

    def write_csv(self, path: str | Path) -> None:
        out = CsvStream([Path(path)], self.columns)
        try:
            out.writerows(self.rows)
        finally:
            out.close()

    def summary(self) -> dict:
        """Distance, speed, estimator and hover-height errors (truth-based where truth exists)."""
        if not self.rows:
            return {}
        phase = np.array([r[1] for r in self.rows])
        t = self.column("t")
        est = np.stack([self.column(c) for c in ("est_x", "est_y", "est_z")], axis=1)
        true = np.stack([self.column(c) for c in ("true_x", "true_y", "true_z")], axis=1)
        have_truth = bool(np.isfinite(true).all())
        path = true if have_truth else est
        airborne = ~np.isin(phase, ["preflight", "landed", "aborted"])
        out: dict = {}
        steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
        out["distance_m"] = float(steps.sum())
        vel = np.stack([self.column(c) for c in (("true_vx", "true_vy", "true_vz") if have_truth else ("est_vx", "est_vy", "est_vz"))], axis=1)
        out["peak_speed_mps"] = float(np.linalg.norm(vel, axis=1).max())
        if have_truth and airborne.any():
            err = np.linalg.norm(est[airborne] - true[airborne], axis=1)
            out["estimator_rms_error_m"] = float(np.sqrt(np.mean(err**2)))
            out["estimator_max_error_m"] = float(err.max())
        else:
            out["estimator_rms_error_m"] = None
        # hover height: true height against the commanded one, settled in the level-flight phases
        sp_z = self.column("sp_z")
        hover = np.isin(phase, LEVEL_PHASES)
        settled = np.zeros_like(hover)
        entered = None
        for i in range(len(phase)):
            if hover[i]:
                if entered is None or not hover[i - 1]:
                    entered = t[i]
                settled[i] = t[i] - entered >= HOVER_SETTLE_S
        sel = settled & np.isfinite(sp_z)
        if have_truth and sel.any():
            out["hover_height_rms_error_m"] = float(np.sqrt(np.mean((true[sel, 2] - sp_z[sel]) ** 2)))
        else:
            out["hover_height_rms_error_m"] = None
        return out
