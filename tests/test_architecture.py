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


# dataset generation renders in the SITL world (DESIGN.md: "dataset generation may use it"): these
# modules, and only these, may import gatenav.sitl; everything else in perception stays banned
SITL_ALLOWED = {
    "perception/datasets/domains.py",
    "perception/datasets/poses.py",
    "perception/datasets/labels.py",
    "perception/datasets/generate.py",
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
        and not (mod.startswith("gatenav.sitl") and f.relative_to(ROOT).as_posix() in SITL_ALLOWED)
    ]
    assert not bad, bad


def test_sitl_exemptions_are_exactly_the_generation_modules():
    """Each exempted module exists and does use the simulator; nothing else in perception imports it."""
    users = {
        f.relative_to(ROOT).as_posix()
        for f in (ROOT / "perception").rglob("*.py")
        if any(m == "gatenav.sitl" or m.startswith("gatenav.sitl.") for m in _imports(f))
    }
    assert users == SITL_ALLOWED


def test_runtime_perception_does_not_load_the_simulator():
    """Importing perception's non-generation modules (relative imports included) never loads gatenav.sitl."""
    import subprocess
    import sys

    mods = ["gatenav.perception", "gatenav.perception.augment", "gatenav.perception.datasets",
            "gatenav.perception.datasets.format", "gatenav.perception.datasets.spec",
            "gatenav.perception.datasets.inspect", "gatenav.perception.datasets.cli"]
    code = "import importlib, sys\n" + "".join(f"importlib.import_module({m!r})\n" for m in mods) + (
        "bad = [m for m in sys.modules if m.startswith('gatenav.sitl')]\nassert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT.parent)


def test_nothing_above_the_hal_reads_wall_clock_for_control():
    # the mission runner may time the run (wall_time_s), but no module may sleep on the wall clock
    for package in ("mission", "control"):
        for f in (ROOT / package).rglob("*.py"):
            assert "time.sleep(" not in f.read_text(), f
