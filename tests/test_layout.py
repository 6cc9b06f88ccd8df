"""The package layout is a stack of layers: a module imports only its own layer and the layers below.

    0  act3d.types, geometry, errors, views, atomic, progress,    plain data, numpy maths, errors,
       typed_config                                               config dataclasses from dicts
    1  act3d.model, act3d.data, act3d.sim                         the network, demo data, the simulator
    2  act3d.policy                                               observation in, keypose out
    3  act3d.train, act3d.real_robot, act3d.viz                        training, the robot side, visualisation
    4  act3d.workflows                                            whole jobs (evaluate, quickstart, benchmark)
    5  act3d.cli                                                  the ``act3d`` command

Imports are read with ``ast`` (also those inside functions), so a lazy import counts too.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "act3d"
LAYERS = {
    "types": 0, "geometry": 0, "errors": 0, "views": 0, "atomic": 0, "progress": 0, "configs": 0, "typed_config": 0,
    "model": 1, "data": 1, "sim": 1,
    "policy": 2,
    "train": 3, "real_robot": 3, "viz": 3,
    "workflows": 4,
    "cli": 5,
}
# layer-1 and layer-3 packages are siblings: one may use another only where listed here
SIBLING_IMPORTS = {("sim", "data")}  # the simulator records demos in the demo-file format
# known exceptions, each with its reason (fix them rather than add more)
EXCEPTIONS: set[tuple[str, str]] = set()


def _part(module: str) -> str | None:
    """``act3d.train.loop`` -> ``train``; ``act3d`` itself -> None."""
    parts = module.split(".")
    return parts[1] if parts[0] == "act3d" and len(parts) > 1 else None


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    package = ".".join(path.relative_to(SRC.parent).with_suffix("").parts[:-1])
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.append((node.lineno, name))
            if name == "act3d":  # from act3d import geometry
                found += [(node.lineno, f"act3d.{a.name}") for a in node.names]
    return [(line, name) for line, name in found if name.split(".")[0] == "act3d"]


def test_every_package_has_a_layer():
    tops = {p.stem if p.is_file() else p.name for p in SRC.iterdir()
            if (p.suffix == ".py" and p.stem != "__init__") or (p.is_dir() and not p.name.startswith("__"))}
    assert tops == set(LAYERS), f"give each top-level module a layer: {sorted(tops ^ set(LAYERS))}"


def test_low_layers_never_import_high_ones():
    bad = []
    for path in sorted(SRC.rglob("*.py")):
        here = _part(".".join(path.relative_to(SRC.parent).with_suffix("").parts))
        if here is None:
            continue
        for line, name in _imports(path):
            there = _part(name)
            if there is None or there == here or (str(path.relative_to(SRC.parent)), name) in EXCEPTIONS:
                continue
            if LAYERS[there] > LAYERS[here]:
                bad.append(f"{path.relative_to(SRC.parent)}:{line} (layer {LAYERS[here]}) imports {name} "
                           f"(layer {LAYERS[there]})")
            elif LAYERS[there] == LAYERS[here] and LAYERS[here] > 0 and (here, there) not in SIBLING_IMPORTS:
                bad.append(f"{path.relative_to(SRC.parent)}:{line} imports its sibling {name}")
    assert not bad, "\n".join(bad)


def _loaded_after(code: str) -> set[str]:
    """Top-level package names in sys.modules after running ``code`` in a fresh interpreter (the probe runs on a
    line of its own, after ``code``, so it runs whatever ``code`` ends with)."""
    probe = code + "\nimport sys; print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    return set(out.stdout.split())


@pytest.mark.parametrize("module", ["act3d.real_robot.client", "act3d.real_robot.wire", "act3d.real_robot.sensors",
                                    "act3d.real_robot.control_loop", "act3d.real_robot.operator_demos",
                                    "act3d.real_robot.calibration", "act3d.views"])
def test_the_robot_side_imports_without_torch(module):
    loaded = _loaded_after(f"import {module}")
    assert "torch" not in loaded and "mujoco" not in loaded, sorted(loaded)
    assert loaded & {"numpy", "act3d"} == {"numpy", "act3d"}


def test_act3d_help_imports_neither_torch_nor_mujoco():
    loaded = _loaded_after("import contextlib, io; from act3d.cli import main\n"
                           "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit): "
                           "main(['--help'])")
    assert "act3d" in loaded  # the probe ran
    assert not loaded & {"torch", "mujoco", "robosuite", "triton", "plotly", "h5py"}, sorted(loaded)


def test_tests_share_helpers_through_fixture_modules_only():
    """A test module imports helpers from ``conftest`` / ``fixtures_*`` / ``synthetic_scenes``, never from
    another test module (so running one test file never runs, or depends on, another)."""
    tests = Path(__file__).resolve().parent
    bad = [f"{path.name}:{line} imports {name}" for path in sorted(tests.glob("*.py"))
           for line, name in _all_imports(path) if name.split(".")[0].startswith("test_")]
    assert not bad, bad


def _all_imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.append((node.lineno, node.module))
    return found
