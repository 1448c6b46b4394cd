"""The layers of docs/architecture.md, kept true by walking the imports: no exemptions.

Every module of gatenav belongs to exactly one layer (the longest matching prefix in ``LAYERS``)
and imports only from its own layer or the ones below. Imports inside ``if TYPE_CHECKING:``
blocks are annotations, not dependencies, and are not counted; imports inside functions are.
On top of the layers, the folders' import graph has no cycle: no folder imports one that
imports it back.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "gatenav"

CONTRACTS, ONBOARD, VEHICLES, TOOLS = range(4)
LAYER_NAMES = ("contracts", "onboard", "vehicles", "tools")
# module prefix -> layer; the longest prefix that matches a module wins
LAYERS = {
    "gatenav.hal": CONTRACTS,  # interfaces, types, geometry and camera model, config base, the AI-deck link
    "gatenav.control": ONBOARD,
    "gatenav.mission": ONBOARD,
    "gatenav.perception": ONBOARD,  # models, the runtime detector, the detector registry
    "gatenav.hal.backends": VEHICLES,  # the SITL adapter, cflib, pymavlink, the backend registry
    "gatenav.sitl": VEHICLES,
    "gatenav.perception.offline": TOOLS,  # datasets, training, evaluation, quantization, export
    "gatenav.mission.runner": TOOLS,  # builds a backend, flies, writes the run folder
    "gatenav.sitl.serve": TOOLS,  # the SITL's command line: loads a whole config
    "gatenav.config": TOOLS,  # composes every owner's config section
    "gatenav.cli": TOOLS,
    "gatenav": TOOLS,
}


def _modules() -> dict[str, Path]:
    out = {}
    for f in ROOT.rglob("*.py"):
        parts = f.relative_to(ROOT.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = f
    return out


MODULES = _modules()


def layer_of(module: str) -> int:
    best = max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len)
    return LAYERS[best]


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return skip


def imports_of(module: str) -> set[str]:
    """gatenav modules that ``module`` imports at run time (absolute and relative imports)."""
    path = MODULES[module]
    tree = ast.parse(path.read_text())
    skip = _type_checking_nodes(tree)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            names = [target] + [f"{target}.{a.name}" for a in node.names]
        else:
            continue
        for n in names:
            # the deepest gatenav module the name points into
            while n and n not in MODULES:
                n = n.rpartition(".")[0]
            if n.startswith("gatenav") and n != module:
                found.add(n)
    return found


def _folder(module: str) -> str:
    return module if MODULES[module].name == "__init__.py" else module.rpartition(".")[0]


def test_every_module_has_a_layer():
    assert MODULES, "no modules found"
    assert all(layer_of(m) in range(4) for m in MODULES)


@pytest.mark.parametrize("layer", range(4), ids=LAYER_NAMES)
def test_imports_point_down_only(layer):
    bad = sorted(
        f"{m} ({LAYER_NAMES[layer]}) imports {t} ({LAYER_NAMES[layer_of(t)]})"
        for m in MODULES if layer_of(m) == layer
        for t in imports_of(m) if layer_of(t) > layer
    )
    assert not bad, "\n".join(bad)


def test_no_folder_imports_one_that_imports_it_back():
    graph: dict[str, set[str]] = {}
    for m in MODULES:
        a = _folder(m)
        graph.setdefault(a, set())
        for t in imports_of(m):
            b = _folder(t)
            # a package's own __init__ re-exporting its children is not a dependency cycle
            if b != a and not (MODULES[m].name == "__init__.py" and b.startswith(a + ".")):
                graph[a].add(b)
    # Tarjan's strongly connected components
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_no_module_imports_one_that_imports_it_back():
    """Within a folder too: the module graph (function-level imports included) has no cycle."""
    graph = {m: {t for t in imports_of(m) if not (MODULES[m].name == "__init__.py" and t.startswith(m + "."))}
             for m in MODULES}
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(v: str, path: list[str]) -> None:
        state[v] = 1
        for w in graph[v]:
            if state.get(w) == 1:
                raise AssertionError(" -> ".join(path[path.index(w):] + [v, w]) if w in path else f"{v} -> {w}")
            if w not in state:
                visit(w, path + [v])
        state[v] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


def test_the_checker_sees_a_violation():
    """The walker is not vacuous: known downward imports are found, with their layers."""
    ibvs = imports_of("gatenav.control.ibvs")
    assert "gatenav.hal.camera_model" in ibvs and layer_of("gatenav.hal.camera_model") == CONTRACTS
    gap8 = imports_of("gatenav.sitl.gap8")
    assert any(t.startswith("gatenav.perception") for t in gap8) and layer_of("gatenav.sitl.gap8") == VEHICLES
    assert layer_of("gatenav.perception.offline.datasets.generate") == TOOLS
    assert layer_of("gatenav.hal.backends.sitl") == VEHICLES and layer_of("gatenav.hal.types") == CONTRACTS


def test_onboard_code_does_not_load_the_simulator():
    """Importing every onboard module (relative imports and package __init__s included) loads no
    gatenav.sitl, no backend, no tool, and not PyBullet."""
    onboard = sorted(m for m in MODULES if layer_of(m) <= ONBOARD)
    code = "import importlib, sys\n" + "".join(f"importlib.import_module({m!r})\n" for m in onboard) + (
        "bad = [m for m in sys.modules if m.startswith(('gatenav.sitl', 'gatenav.hal.backends', "
        "'gatenav.perception.offline', 'gatenav.mission.runner', 'pybullet')) or m == 'gatenav.config']\n"
        "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT.parent)


def test_nothing_above_the_hal_reads_wall_clock_for_control():
    # the mission runner may time the run (wall_time_s), but no module may sleep on the wall clock
    for package in ("mission", "control"):
        for f in (ROOT / package).rglob("*.py"):
            assert "time.sleep(" not in f.read_text(), f
