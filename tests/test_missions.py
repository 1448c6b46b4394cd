"""The mission extension point: a kind registered by a test flies the SITL by config, through the
``Mission`` contract only; the shipped kinds are the registry's."""

from __future__ import annotations

import ast
import csv
import math
from pathlib import Path

import pytest

from gatenav.config import ConfigError, load_config
from gatenav.hal.interfaces import Hal
from gatenav.hal.types import StopSetpoint
from gatenav.mission import registry
from gatenav.mission.base import VISION_LOG_COLUMNS, Mission
from gatenav.mission.phases import PhaseMachine
from gatenav.mission.registry import build_mission, mission_kinds, register_mission
from gatenav.mission.runner import run_mission

ROOT = Path(__file__).resolve().parents[1]


class Hop(PhaseMachine):
    """Take off to a low height, land at once: the smallest mission worth flying."""

    log_columns = ("hop_z_sp_m",)

    def __init__(self, cfg) -> None:
        super().__init__(cfg)
        self.top_m = 0.0

    def step(self, t, est, dt):
        if self.done:
            return StopSetpoint(t)
        if self.phase.name == "preflight":
            sp = self._preflight(t, est)
            if self.phase.name == "preflight" or self.done:
                return sp
        if self.phase.name == "takeoff":
            sp = self._takeoff(t, est)
            self.top_m = max(self.top_m, est.position[2])
            if sp is not None:
                return sp
            self._enter("land", t)
        return self._landing(t, est, dt)

    def log_values(self):
        return (self._z_sp,)

    def summary_fields(self, summary, report):
        return {"hop_top_m": round(self.top_m, 3), "hop_saw_truth": "judge" in report}


HOP = {
    "mission.kind": "hop",
    "mission.takeoff_height_m": 0.3,
    "mission.takeoff_settle_s": 0.5,
    "sitl.world": "empty_room",
    "sitl.sensors.camera.enabled": False,
    "sitl.gap8.detector": "oracle",
}


@pytest.fixture
def scratch_registry(monkeypatch):
    """Registrations made in a test are undone after it."""
    monkeypatch.setattr(registry, "_MISSIONS", dict(registry._MISSIONS))


def test_a_registered_kind_flies_by_config_and_reports_its_own_fields(scratch_registry, tmp_path):
    with pytest.raises(ConfigError, match=r"mission\.kind: unknown mission kind 'hop' \(allowed: scripted, gates\)"):
        load_config(None, HOP)
    register_mission("hop", lambda config, hal: Hop(config.mission))
    assert mission_kinds() == ["scripted", "gates", "hop"]
    log = tmp_path / "hop.csv"
    s = run_mission(load_config(None, HOP), out=None, log_csv=log)
    assert s["outcome"] == "landed" and not s["crashed"], s
    assert s["phases"] == ["preflight", "takeoff", "land", "landed"]
    assert s["sim_time_s"] < 6.0  # a couple of seconds in the air
    assert 0.25 < s["hop_top_m"] < 0.4 and s["hop_saw_truth"] is True
    assert "land_reason" not in s and "mission_success" not in s  # the gate mission's fields are its own
    rows = list(csv.reader(open(log)))
    assert rows[0][-1] == "hop_z_sp_m" and not set(VISION_LOG_COLUMNS) & set(rows[0])
    assert max(float(r[-1]) for r in rows[1:]) == pytest.approx(0.3, abs=1e-9)


def test_a_factory_must_return_a_mission(scratch_registry):
    register_mission("hop", lambda config, hal: object())
    with pytest.raises(TypeError, match="not a Mission"):
        build_mission(load_config(None, HOP), hal=None)


def test_the_gate_mission_refuses_a_hal_without_the_aideck_uart():
    cfg = load_config(None, {"mission.kind": "gates"})
    bare = Hal(backend="bare", clock=None, commander=None, estimator=None, imu=None, flow_deck=None, motors=None)
    with pytest.raises(ConfigError, match="mission.kind: gates needs the AI-deck UART, which backend 'sitl'"):
        build_mission(cfg, bare)


def test_the_shipped_kinds_are_missions_with_the_default_hooks_where_they_need_none():
    from gatenav.mission.gate_mission import GateMission
    from gatenav.mission.scripted import ScriptedFlight

    assert issubclass(ScriptedFlight, Mission) and issubclass(GateMission, Mission)
    # the scripted flight keeps the vision columns (NaN), so both logs have today's header
    assert ScriptedFlight.log_columns == GateMission.log_columns == VISION_LOG_COLUMNS
    scripted = ScriptedFlight(load_config(None, {"mission.kind": "scripted"}).mission)
    assert all(math.isnan(v) for v in scripted.log_values()) and len(scripted.log_values()) == 9
    assert scripted.summary_fields({}, {}) == {} and scripted.latest_detection() is None
    assert not ScriptedFlight.flies_gates and GateMission.flies_gates


def test_the_runner_asks_missions_nothing_outside_the_contract():
    """No probing of the mission or the HAL (getattr / hasattr): what the runner needs from them is
    what ``Mission`` and the HAL's interfaces declare."""
    for f in (ROOT / "gatenav" / "mission" / "runner").glob("*.py"):
        tree = ast.parse(f.read_text())
        probes = [ast.unparse(n) for n in ast.walk(tree)
                  if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id in ("getattr", "hasattr")
                  and ast.unparse(n.args[0]).split(".")[0] in ("mission", "hal")]
        assert not probes, (f.name, probes)
