"""Imports flow one way, read from the source (every import statement, lazy and TYPE_CHECKING ones
included):

* rig.plant (the plant's parameters), rig.configs and rig.startup import nothing of rig: both
  sides import them;
* rig.drivers never imports rig's control/session modules nor rig.sim_device;
* rig.sim_device never imports rig's control/session modules;
* rig's control side imports rig.sim_device only where listed below (the embedded default device
  and the few places that need the simulator itself), and the list is kept exact.
"""
from __future__ import annotations

import ast
import functools
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# anyone may import these; they import nothing of rig themselves. rig.startup: the entry points'
# signal handling (stdlib only), shared by `rig` and `sim-device`
NEUTRAL = ("rig.plant", "rig.configs", "rig.startup")

# (importing module, imported rig.sim_device module): why it may
CONTROL_TO_SIM = {
    ("rig.runner", "rig.sim_device.runner"): "the embedded default device (--iface embedded)",
    ("rig.config", "rig.sim_device.device"): "SimConfig: sim.yaml is one of a config directory's four files",
    ("rig.overrides", "rig.sim_device.device"): "SimConfig: the schema of the sim.* override paths",
    ("rig.study.margins", "rig.sim_device.plant"): "LinearPlant.transition: the loop model uses the "
                                                   "simulator's exact ZOH transition",
}


def _packages() -> dict[str, Path]:
    dirs = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]["package-dir"]
    return {name: ROOT / folder for name, folder in dirs.items()}


def _modules() -> dict[str, tuple[Path, bool]]:
    """module name → (file, is a package __init__), every .py of every mapped folder under its
    own mapping (rig/ holds no drivers/ or sim_device/ folder)."""
    out = {}
    for name, folder in _packages().items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("")
            parts = [name, *rel.parts]
            is_pkg = parts[-1] == "__init__"
            if is_pkg:
                parts.pop()
            mod = ".".join(parts)
            if mod not in out or len(name) > len(out[mod][2]):
                out[mod] = (path, is_pkg, name)
    return {m: (p, pkg) for m, (p, pkg, _) in out.items()}


def _imports(module: str, path: Path, is_pkg: bool) -> set[str]:
    """The rig.* modules ``module`` imports (``from rig import x`` counts as rig.x)."""
    package = module if is_pkg else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            found.update(f"{target}.{a.name}" for a in node.names)
    return {m for m in found if m == "rig" or m.startswith("rig.")}


def _side(module: str) -> str:
    for side in ("rig.drivers", "rig.sim_device", *NEUTRAL):
        if module == side or module.startswith(side + "."):
            return side
    return "rig"                                          # control, session, CLI, study...


@functools.lru_cache(maxsize=1)
def _edges() -> tuple[tuple[str, str], ...]:
    mods = _modules()
    edges = []
    for mod, (path, is_pkg) in sorted(mods.items()):
        for target in sorted(_imports(mod, path, is_pkg)):
            # a name imported from a package (from rig.sensing import SCHEMES) is no module: keep the module
            while target not in mods and "." in target:
                target = target.rpartition(".")[0]
            if target != mod:
                edges.append((mod, target))
    return tuple(edges)


def test_the_module_map_is_complete() -> None:
    mods = _modules()
    assert {"rig.plant", "rig.drivers.system", "rig.sim_device.plant", "rig.runner"} <= set(mods)
    assert any(t == "rig.plant" for _, t in _edges())          # the walk sees imports at all


def test_the_neutral_modules_import_nothing_of_rig() -> None:
    bad = [(m, t) for m, t in _edges() if _side(m) in NEUTRAL and _side(t) != _side(m)]
    assert not bad, bad


def test_drivers_import_neither_the_control_side_nor_the_simulator() -> None:
    bad = [(m, t) for m, t in _edges() if _side(m) == "rig.drivers" and _side(t) in ("rig", "rig.sim_device")]
    assert not bad, bad


def test_the_simulator_imports_no_control_or_session_module() -> None:
    bad = [(m, t) for m, t in _edges() if _side(m) == "rig.sim_device" and _side(t) == "rig"]
    assert not bad, bad


def test_the_control_side_imports_the_simulator_only_where_listed() -> None:
    """The plant's parameters come from rig.plant; what is left is this exact list."""
    found = {(m, t) for m, t in _edges() if _side(m) == "rig" and _side(t) == "rig.sim_device"}
    assert found == set(CONTROL_TO_SIM), (sorted(found - set(CONTROL_TO_SIM)), sorted(set(CONTROL_TO_SIM) - found))
    assert not any(t == "rig.sim_device.plant" and m in ("rig.config", "rig.model") for m, t in found)
