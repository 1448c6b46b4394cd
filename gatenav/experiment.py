"""Experiments: a grid of flights (worlds x detectors x start poses x seeds x override sets) from one
YAML file, flown in parallel, resumable, tabulated (docs/experiments.md).

This module reads and expands the file (every flight's config built and validated here, before
anything flies, so a bad file fails with one line naming the field: ``ExperimentError``, a
``ConfigError``, exit 2 from the CLI), holds the one function a worker runs (:func:`fly_one`)
and ties it together (:func:`run_experiment`). It sits beside ``config.py`` because it loads
configs; the executors (a spawned process pool, Ray), results.jsonl and the tables live in
``mission/runner/experiment/``, which know nothing of configs.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import yaml

from gatenav.config import REPO_ROOT, ConfigError, load_config, load_yaml, yaml_problem

BUILTIN_DIR = REPO_ROOT / "configs" / "experiments"
STATS = ("mean", "rate", "median", "max", "min", "sum")
_TOP_KEYS = ("name", "description", "config", "fixed", "axes", "metrics", "bootstrap")
_AXES = ("world", "detector", "start", "seeds", "overrides")


class ExperimentError(ConfigError):
    """A bad experiment file: one line naming the file and the field."""


@dataclass(frozen=True)
class Metric:
    field: str
    stat: str = "mean"
    label: str = ""

    @property
    def name(self) -> str:
        return self.label or (f"{self.field} ({self.stat})" if self.stat != "mean" else self.field)


@dataclass
class Flight:
    """One flight of the grid: where it sits (``cell``, the axis labels but the seed), its seed,
    the overrides on the base config and the config's hash (the resume key, with the seed)."""

    index: int
    cell: str
    seed: int
    overrides: dict[str, Any]
    config_hash: str
    run_dir: str = ""

    def task(self) -> dict:
        return {"index": self.index, "cell": self.cell, "seed": self.seed, "overrides": self.overrides,
                "config_hash": self.config_hash, "run_dir": self.run_dir}


@dataclass
class Experiment:
    name: str
    source: str
    config: str
    fixed: dict[str, Any]
    levels: dict[str, list[tuple[str, dict]]]  # axis -> [(label, overrides)]
    seeds: list[int]
    metrics: list[Metric]
    description: str = ""
    bootstrap: dict = field(default_factory=lambda: {"resamples": 2000, "seed": 0})


def _fail(source: str, where: str, problem: str) -> ExperimentError:
    return ExperimentError(f"experiment error in {source}: {where}: {problem}")


def builtin_names() -> list[str]:
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.yaml"))


def resolve(name_or_path: str) -> Path:
    """A path to an experiment file, or a built-in's name (``configs/experiments/NAME.yaml``)."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    builtin = BUILTIN_DIR / f"{name_or_path}.yaml"
    if builtin.exists():
        return builtin
    raise ExperimentError(f"experiment {name_or_path!r}: no such file, nor a built-in "
                          f"({', '.join(builtin_names() + ['all'])})")


def _dotted(source: str, where: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise _fail(source, where, f"expected a mapping of config fields (dotted names allowed), got {type(value).__name__}")
    return {str(k): v for k, v in value.items()}


def _start_level(source: str, where: str, item: Any, world_gates: dict) -> tuple[str, dict]:
    """A start pose: ``{position_m: [x, y], yaw_deg}`` or, relative to a gate, ``{gate, distance_m,
    angle_deg}``: ``distance_m`` from the gate's centre, ``angle_deg`` off its passage axis (CCW),
    facing the gate (the paper's Table IV approaches)."""
    if not isinstance(item, dict):
        raise _fail(source, where, "expected {position_m: [x, y], yaw_deg: ...} or {gate: NAME, distance_m: ..., angle_deg: ...}")
    allowed = {"label", "position_m", "yaw_deg", "gate", "distance_m", "angle_deg", "set"}
    extra = sorted(set(item) - allowed)
    if extra:
        raise _fail(source, f"{where}.{extra[0]}", f"unknown key (allowed: {', '.join(sorted(allowed))})")
    ov = _dotted(source, f"{where}.set", item.get("set"))
    if "gate" in item:
        gate = world_gates.get(item["gate"])
        if gate is None:
            raise _fail(source, f"{where}.gate", f"{item['gate']!r} is not a gate of the world(s) "
                        f"({', '.join(sorted(world_gates)) or 'none'})")
        try:
            d, a = float(item.get("distance_m", 2.0)), float(item.get("angle_deg", 0.0))
        except (TypeError, ValueError):
            raise _fail(source, f"{where}.distance_m", "distance_m and angle_deg must be numbers") from None
        if not (math.isfinite(d) and d > 0 and math.isfinite(a)):
            raise _fail(source, f"{where}.distance_m", f"must be a finite number > 0, got {item.get('distance_m')}")
        gx, gy = gate.position_m
        h = math.radians(gate.yaw_deg + a)  # the gate's passage axis is its yaw
        x, y = gx - d * math.cos(h), gy - d * math.sin(h)
        yaw = math.degrees(math.atan2(gy - y, gx - x))
        label = str(item.get("label", f"{item['gate']}{a:+g}deg@{d:g}m"))
        return label, {"sitl.start.position_m": [round(x, 6), round(y, 6)], "sitl.start.yaw_deg": round(yaw, 6), **ov}
    if "position_m" not in item:
        raise _fail(source, f"{where}.position_m", "missing (or give gate, distance_m, angle_deg)")
    label = str(item.get("label", f"{item['position_m']}@{item.get('yaw_deg', 0)}deg"))
    out = {"sitl.start.position_m": item["position_m"], **ov}
    if "yaw_deg" in item:
        out["sitl.start.yaw_deg"] = item["yaw_deg"]
    return label, out


def _named_levels(source: str, where: str, items: Any, key: str) -> list[tuple[str, dict]]:
    """world / detector levels: a name, or ``{name, label?, set: {...}}`` (more overrides with it)."""
    if not isinstance(items, list) or not items:
        raise _fail(source, where, "expected a non-empty list")
    out = []
    for i, it in enumerate(items):
        if isinstance(it, str):
            out.append((it, {key: it}))
        elif isinstance(it, dict) and isinstance(it.get("name"), str):
            extra = sorted(set(it) - {"name", "label", "set"})
            if extra:
                raise _fail(source, f"{where}.{i}.{extra[0]}", "unknown key (allowed: label, name, set)")
            out.append((str(it.get("label", it["name"])), {key: it["name"], **_dotted(source, f"{where}.{i}.set", it.get("set"))}))
        else:
            raise _fail(source, f"{where}.{i}", f"expected a name or {{name: ..., set: {{...}}}}, got {it!r}")
    return out


def _seeds(source: str, value: Any) -> list[int]:
    where = "axes.seeds"
    if isinstance(value, dict):
        extra = sorted(set(value) - {"first", "count"})
        if extra:
            raise _fail(source, f"{where}.{extra[0]}", "unknown key (allowed: count, first)")
        first, count = value.get("first", 0), value.get("count")
        if not isinstance(first, int) or not isinstance(count, int) or first < 0 or count < 1:
            raise _fail(source, where, f"expected first >= 0 and count >= 1 (whole numbers), got {value!r}")
        return list(range(first, first + count))
    if isinstance(value, int) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value):
        raise _fail(source, where, f"expected a list of whole numbers >= 0 or {{first, count}}, got {value!r}")
    if len(set(value)) != len(value):
        raise _fail(source, where, f"a seed is given twice in {value}")
    return list(value)


def load_experiment(name_or_path: str) -> Experiment:
    path = resolve(name_or_path)
    source = str(path)
    try:
        data = load_yaml(path.read_text())
    except OSError as err:
        raise ExperimentError(f"experiment error: cannot read {path}: {err.strerror or err}") from None
    except yaml.YAMLError as err:
        raise ExperimentError(f"experiment error in {source}: not valid YAML ({yaml_problem(err)})") from None
    if not isinstance(data, dict):
        raise ExperimentError(f"experiment error in {source}: the file must hold a mapping, got {type(data).__name__}")
    extra = sorted(set(data) - set(_TOP_KEYS))
    if extra:
        raise _fail(source, extra[0], f"unknown key (allowed: {', '.join(_TOP_KEYS)})")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name or "/" in name:
        raise _fail(source, "name", f"expected a name without '/', got {name!r}")
    config = data.get("config") or "configs/sitl.yaml"
    cpath = Path(config)
    if not cpath.is_absolute():  # next to the experiment file, else from the repository root
        cpath = path.parent / config if (path.parent / config).exists() else REPO_ROOT / config
    if not cpath.exists():
        raise _fail(source, "config", f"{config}: no such file (looked next to the experiment file and in {REPO_ROOT})")
    fixed = _dotted(source, "fixed", data.get("fixed"))
    axes = data.get("axes") or {}
    if not isinstance(axes, dict):
        raise _fail(source, "axes", f"expected a mapping of axes ({', '.join(_AXES)})")
    extra = sorted(set(axes) - set(_AXES))
    if extra:
        raise _fail(source, f"axes.{extra[0]}", f"unknown axis (allowed: {', '.join(_AXES)})")
    levels: dict[str, list[tuple[str, dict]]] = {}
    if "world" in axes:
        levels["world"] = _named_levels(source, "axes.world", axes["world"], "sitl.world")
    if "detector" in axes:
        levels["detector"] = _named_levels(source, "axes.detector", axes["detector"], "sitl.gap8.detector")
    if "start" in axes:
        items = axes["start"]
        if not isinstance(items, list) or not items:
            raise _fail(source, "axes.start", "expected a non-empty list of start poses")
        gates = _world_gates(source, levels, fixed, cpath)
        levels["start"] = [_start_level(source, f"axes.start.{i}", it, gates) for i, it in enumerate(items)]
    if "overrides" in axes:
        items = axes["overrides"]
        if not isinstance(items, list) or not items:
            raise _fail(source, "axes.overrides", "expected a non-empty list of {label, set}")
        lv = []
        for i, it in enumerate(items):
            if not isinstance(it, dict) or "label" not in it:
                raise _fail(source, f"axes.overrides.{i}", "expected {label: NAME, set: {field: value, ...}}")
            lv.append((str(it["label"]), _dotted(source, f"axes.overrides.{i}.set", it.get("set"))))
        levels["overrides"] = lv
    for axis, lv in levels.items():
        labels = [label for label, _ in lv]
        dup = sorted({x for x in labels if labels.count(x) > 1})
        if dup:
            raise _fail(source, f"axes.{axis}", f"label {dup[0]!r} is given twice")
    seeds = _seeds(source, axes.get("seeds", [0]))
    metrics_raw = data.get("metrics")
    if not isinstance(metrics_raw, list) or not metrics_raw:
        raise _fail(source, "metrics", "expected a non-empty list of {field, stat} (stat: " + ", ".join(STATS) + ")")
    metrics = []
    for i, m in enumerate(metrics_raw):
        if isinstance(m, str):
            m = {"field": m}
        if not isinstance(m, dict) or not isinstance(m.get("field"), str):
            raise _fail(source, f"metrics.{i}", f"expected a field name or {{field, stat, label}}, got {m!r}")
        extra = sorted(set(m) - {"field", "stat", "label"})
        if extra:
            raise _fail(source, f"metrics.{i}.{extra[0]}", "unknown key (allowed: field, label, stat)")
        stat = m.get("stat", "mean")
        if stat not in STATS:
            raise _fail(source, f"metrics.{i}.stat", f"{stat!r} is not one of {', '.join(STATS)}")
        metrics.append(Metric(m["field"], stat, str(m.get("label", ""))))
    boot = {"resamples": 2000, "seed": 0, **(data.get("bootstrap") or {})}
    if set(boot) - {"resamples", "seed"} or not isinstance(boot["resamples"], int) or boot["resamples"] < 1 \
            or not isinstance(boot["seed"], int):
        raise _fail(source, "bootstrap", f"expected {{resamples: N >= 1, seed: N}}, got {data.get('bootstrap')!r}")
    return Experiment(name, source, str(cpath.absolute()), fixed, levels, seeds, metrics, str(data.get("description", "")), boot)


def _world_gates(source: str, levels: dict, fixed: dict, cpath: Path) -> dict:
    from gatenav.sitl.world import load_world

    worlds = [ov["sitl.world"] for _, ov in levels.get("world", [])]
    if not worlds:
        worlds = [fixed.get("sitl.world") or load_config(cpath).sitl.world]
    gates = {}
    for w in worlds:
        try:
            spec = load_world(w)
        except ConfigError as err:
            raise _fail(source, "axes.world", str(err)) from None
        for g in spec.gates:
            gates.setdefault(g.name, g)
    return gates


def config_hash(cfg) -> str:
    return hashlib.sha256(cfg.model_dump_json().encode()).hexdigest()[:16]


def expand(exp: Experiment, seeds: int | None = None, limit: int | None = None,
           extra: dict[str, Any] | None = None) -> list[Flight]:
    """The grid, in order (the axes' order, seeds innermost), every config validated; ``seeds`` keeps
    the first N seeds, ``limit`` the first N flights, ``extra`` (``--set``) goes over everything."""
    import itertools

    axes = [a for a in _AXES if a in exp.levels]
    use_seeds = exp.seeds[:seeds] if seeds else exp.seeds
    flights: list[Flight] = []
    for combo in itertools.product(*(exp.levels[a] for a in axes)):
        cell = "/".join(f"{a}={label}" for a, (label, _) in zip(axes, combo)) or "all"
        for seed in use_seeds:
            ov = dict(exp.fixed)
            for _, lv in combo:
                ov.update(lv)
            ov.update(extra or {})
            ov["seed"] = seed
            try:
                cfg = load_config(exp.config, ov)
            except ConfigError as err:
                raise ExperimentError(f"experiment error in {exp.source}: cell {cell}, seed {seed}: {err}") from None
            flights.append(Flight(len(flights), cell, seed, ov, config_hash(cfg)))
            if limit and len(flights) >= limit:
                return flights
    return flights


def scalar_fields(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if isinstance(v, (int, float, str, bool)) or v is None}


def derived_fields(summary: dict) -> dict:
    """Figures the tables use that the summary holds only inside ``backend_report``: the first
    gate's passages (the world's first gate, the one an approach faces)."""
    report = summary.get("backend_report") or {}
    judge = report.get("judge") or {}
    passages = judge.get("passages") or []
    gates = report.get("gates") or []
    first = gates[0]["name"] if gates else None
    fwd = [p for p in passages if p.get("direction") == "forward"]
    first_fwd = [p for p in fwd if p.get("gate") == first]
    return {
        "forward_passages": len(fwd),
        "first_gate_s": first_fwd[0]["t"] if first_fwd else None,
        # Table IV's criterion (benchmarks/bench_mission.py approaches): through the first gate, front
        # to back, with no collision
        "approach_success": bool(first_fwd) and summary.get("collisions", 0) == 0,
    }


def fly_one(task: dict) -> dict:
    """Fly ``task`` (``config``, ``overrides``, ``run_dir``, ...) and return its results line."""
    w0 = time.perf_counter()
    rec = {"index": task["index"], "cell": task["cell"], "seed": task["seed"], "config_hash": task["config_hash"],
           "run_dir": task["run_dir"]}
    try:
        from gatenav.mission.runner.experiment.report import compress_log
        from gatenav.mission.runner.run import run_mission

        cfg = load_config(task["config"], task["overrides"])
        summary = run_mission(cfg, out=None, run_dir=task["run_dir"], gif=False)
        # ~13 MB of 100 Hz text a full-battery flight, ~2.8x smaller gzipped (<1 s); the plots read either
        compress_log(task["run_dir"])
        # a flight a SIGINT / SIGTERM stopped (Ctrl-C reaches the workers too) is flown again on resume
        status = "interrupted" if summary.get("outcome") == "interrupted" else "ok"
        rec.update(status=status, summary=scalar_fields(summary), derived=derived_fields(summary))
    except Exception as err:  # the experiment goes on; the line says what went wrong
        rec.update(status="failed", error=f"{type(err).__name__}: {' '.join(str(err).split())}"[:500])
    rec["wall_s"] = round(time.perf_counter() - w0, 3)
    return rec


def run_experiment(exp: Experiment, out_dir: str | Path, workers: int = 1, executor: str = "local",
                   ray_address: str | None = None, retry_failed: bool = False, seeds: int | None = None,
                   limit: int | None = None, extra: dict | None = None, progress: TextIO | None = None) -> dict:
    """Fly what of ``exp``'s grid results.jsonl in ``out_dir`` does not hold yet, then write
    table.md, table.json and the plots; returns ``{flown, skipped, table, note, ...}``. The progress
    line goes to ``progress`` (the CLI: stderr). Run folders are absolute paths: a worker (a Ray
    node) need not share this process's working folder, only the file system."""
    from gatenav.mission.runner.experiment import (Progress, plot_cells, read_results, run_flights, slug, tabulate,
                                                   write_tables)
    from gatenav.mission.runner.outputs import check_output_path

    out_dir = Path(out_dir)
    check_output_path("--out", out_dir, folder=True)
    flights = expand(exp, seeds=seeds, limit=limit, extra=extra)
    results = out_dir / "results.jsonl"
    have = read_results(results)
    todo = []
    for f in flights:
        f.run_dir = str(out_dir.absolute() / "flights" / slug(f.cell) / f"seed{f.seed}-{f.config_hash[:8]}")
        old = have.get((f.config_hash, f.seed))
        if old is None or old["status"] == "interrupted" or (retry_failed and old["status"] != "ok"):
            todo.append({**f.task(), "config": exp.config})
    prog = Progress(exp.name, len(todo), workers if executor == "local" else max(1, workers), progress)
    if progress is not None:
        print(f"experiment {exp.name}: {len(flights)} flights in the grid, {len(flights) - len(todo)} already in "
              f"{results}, {len(todo)} to fly", file=progress, flush=True)
    if todo:
        run_flights(fly_one, todo, results, workers, executor, ray_address, prog)
    have = read_results(results)
    records = [have[(f.config_hash, f.seed)] for f in flights if (f.config_hash, f.seed) in have]
    table = tabulate(exp.name, exp.metrics, exp.bootstrap, records)
    write_tables(table, exp.metrics, out_dir, exp.description)
    note = plot_cells(records, out_dir)
    return {"flights": len(flights), "flown": len(todo), "skipped": len(flights) - len(todo), "table": table,
            "records": records, "note": note, "out": str(out_dir)}
