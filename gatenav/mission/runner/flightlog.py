"""One row per control tick, and the summary figures computed from it.

Plots and summaries are made from logs, never from live state. A row is the
vehicle's columns (``VEHICLE_COLUMNS``: estimate, truth, setpoint) and then
the mission's own (its ``log_columns``; by default the vision columns, NaN
when it saw nothing). Ground truth columns are NaN when the backend has no
truth source.
"""

from __future__ import annotations

import csv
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
LEVEL_PHASES = ("hover", "hold", "navigate", "traverse", "turn", "search")

# hover figures skip this long after entering a hover segment (the transient of the manoeuvre before)
HOVER_SETTLE_S = 1.0


@dataclass
class FlightLog:
    rows: list[tuple] = field(default_factory=list)
    mission_columns: tuple[str, ...] = VISION_LOG_COLUMNS  # the mission's log_columns

    @property
    def columns(self) -> tuple[str, ...]:
        return VEHICLE_COLUMNS + self.mission_columns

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
        self.rows.append((t, phase, *est.position, *est.velocity, *est.attitude, *tp, *tv, *ta, kind, *spv, *extra))

    def column(self, name: str) -> np.ndarray:
        i = self.columns.index(name)
        return np.array([r[i] for r in self.rows])

    def write_csv(self, path: str | Path) -> None:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.columns)
            w.writerows(self.rows)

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
