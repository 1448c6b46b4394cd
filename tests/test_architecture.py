"""The package table of DESIGN.md, kept true by walking the imports."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "gatenav"

# package -> packages it must not import (at module level or anywhere)
FORBIDDEN = {
    "hal": ("gatenav.sitl", "gatenav.mission"),
    "mission": ("gatenav.sitl",),
    "control": ("gatenav.sitl",),
    "perception": ("gatenav.sitl",),
}


def _imports(path: Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_layer_boundaries(package):
    files = list((ROOT / package).rglob("*.py"))
    assert files, f"gatenav/{package} has no modules"
    bad = [
        f"{f.relative_to(ROOT.parent)} imports {mod}"
        for f in files
        for mod in _imports(f)
        if any(mod == x or mod.startswith(x + ".") for x in FORBIDDEN[package])
    ]
    assert not bad, bad


def test_nothing_above_the_hal_reads_wall_clock_for_control():
    # the mission runner may time the run (wall_time_s), but no module may sleep on the wall clock
    for package in ("mission", "control"):
        for f in (ROOT / package).rglob("*.py"):
            assert "time.sleep(" not in f.read_text(), f
