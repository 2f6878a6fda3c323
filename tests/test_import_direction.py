"""Imports flow one way, read from the source (every import statement, lazy and TYPE_CHECKING ones
included):

* rig.plant (the plant's parameters), rig.configs, rig.startup and rig.config_io (strict YAML) import
  nothing of rig but each other: both sides import them;
* rig.drivers never imports rig's control/session modules nor rig.sim_device;
* rig.sim_device never imports rig's control/session modules;
* rig's control side imports rig.sim_device only where listed below (the embedded default device
  and the few places that need the simulator itself), and the list is kept exact.

And rig's modules form no import cycle (lazy imports included, ``if TYPE_CHECKING:`` ones left out:
they never run), nor use each other's private names (``_x`` of another module's class or module).
"""
from __future__ import annotations

import ast
import functools
import tomllib
from pathlib import Path
from typing import Iterator, Mapping

import pytest

ROOT = Path(__file__).resolve().parents[1]
# anyone may import these; they import nothing of rig themselves. rig.startup: the entry points'
# signal handling (stdlib only), shared by `rig` and `sim-device`
NEUTRAL = ("rig.plant", "rig.configs", "rig.startup", "rig.config_io")

# (importing module, imported rig.sim_device module): why it may
CONTROL_TO_SIM = {
    ("rig.runner", "rig.sim_device.runner"): "the embedded default device (--iface embedded)",
    ("rig.config.load", "rig.sim_device.device"): "SimConfig: sim.yaml is one of a config directory's four files",
    ("rig.config.overrides", "rig.sim_device.device"): "SimConfig: the schema of the sim.* override paths",
    ("rig.analysis.margins", "rig.sim_device.plant"): "LinearPlant.transition: the loop model uses the "
                                                   "simulator's exact ZOH transition",
    ("rig.analysis.identify", "rig.sim_device.friction"): "FrictionPlant: the identification's model is the "
                                                         "simulator's exact friction integration",
}

# (class, private name): why code outside the class's module may use it, on ``self`` only (a
# subclass in another module). Each entry is a base class's hook for its subclasses.
PROTECTED = {
    ("rig.drivers.system.SystemInterface", "_malformed"): "counts a malformed frame for a profile's handlers",
    ("rig.drivers.system.SystemInterface", "_error_frame"): "a profile's handling of a bus error frame",
    ("rig.drivers.system.SyncedSystem", "_await_status"): "the lockstep wait of a profile's read()",
    ("rig.drivers.system.SyncedSystem", "_on_truth"): "the sim_truth frame handler a profile registers",
    ("rig.drivers.system.SyncedSystem", "_handle_other"): "a profile's frames besides the tick's answer",
    ("rig.drivers.system.SyncedSystem", "_leftover"): "a frame a profile's wait took but does not consume",
    ("rig.drivers.system.SyncedSystem", "_stale"): "a profile's count of a position answer that came too late",
    ("rig.drivers.system.SyncedSystem", "_rx_queue"): "the in-process receive queue a profile's lockstep wait drains",
}
# (using module, class, private name): why that module may use it on any object
SHARED: dict[tuple[str, str, str], str] = {}


def _packages() -> dict[str, Path]:
    dirs = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]["package-dir"]
    return {name: ROOT / folder for name, folder in dirs.items()}


def _modules(packages: dict[str, Path]) -> dict[str, tuple[Path, bool]]:
    """module name → (file, is a package __init__), every .py of every mapped folder under its
    own mapping (rig/ holds no drivers/ or sim_device/ folder)."""
    out = {}
    for name, folder in packages.items():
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


@functools.lru_cache(maxsize=1)
def _rig_modules() -> dict[str, tuple[Path, bool]]:
    return _modules(_packages())


@functools.lru_cache(maxsize=None)
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def _is_type_checking(test: ast.expr) -> bool:
    """``if TYPE_CHECKING:`` or ``if typing.TYPE_CHECKING:``."""
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _nodes(tree: ast.AST, type_checking: bool) -> Iterator[ast.AST]:
    """Every node of ``tree``, function bodies included; without ``type_checking`` the bodies of
    ``if TYPE_CHECKING:`` are left out (their ``else`` is kept): those imports never run."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        if not type_checking and isinstance(node, ast.If) and _is_type_checking(node.test):
            todo.extend(node.orelse)
            todo.append(node.test)
            continue
        todo.extend(ast.iter_child_nodes(node))


def _from_target(module: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    """The absolute name of what ``from <target> import ...`` in ``module`` names as target."""
    if not node.level:
        return node.module or ""
    package = module if is_pkg else module.rpartition(".")[0]
    base = package.split(".")
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _owning_module(name: str, mods: dict[str, tuple[Path, bool]]) -> str | None:
    """The module ``name`` lies in: itself, else its longest prefix that is a module (a name
    imported from a package, ``from rig.sensing import SCHEMES``, belongs to the package)."""
    while name not in mods and "." in name:
        name = name.rpartition(".")[0]
    return name if name in mods else None


def _imports(module: str, mods: dict[str, tuple[Path, bool]], type_checking: bool) -> dict[str, int]:
    """The modules of ``mods`` that ``module`` imports → the line of its first such import.
    ``import a.b`` imports a.b; ``from pkg import name`` imports pkg.name when that is a module, else pkg."""
    path, is_pkg = mods[module]
    found: dict[str, int] = {}
    for node in _nodes(_tree(path), type_checking):
        if isinstance(node, ast.Import):
            targets = [_owning_module(a.name, mods) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _from_target(module, is_pkg, node)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else _owning_module(base, mods)
                       for a in node.names]
        else:
            continue
        for target in targets:
            if target is not None and target != module:
                found[target] = min(found.get(target, node.lineno), node.lineno)
    return found


@functools.lru_cache(maxsize=2)
def _edges(type_checking: bool = True) -> tuple[tuple[str, str], ...]:
    """(importer, imported) over rig's modules; the direction rules below count every import
    statement, TYPE_CHECKING ones included (a type is a dependency too)."""
    mods = _rig_modules()
    return tuple((mod, target) for mod in sorted(mods) for target in sorted(_imports(mod, mods, type_checking)))


def _side(module: str) -> str:
    for side in ("rig.drivers", "rig.sim_device", *NEUTRAL):
        if module == side or module.startswith(side + "."):
            return side
    return "rig"                                          # control, session, CLI, study...


def import_cycles(mods: dict[str, tuple[Path, bool]]) -> list[str]:
    """Every elementary import cycle among ``mods`` (lazy imports included, ``if TYPE_CHECKING:``
    excluded), shortest first, each as ``a (line n) → b (line m) → a``: the line of the import
    that leads on. A strongly connected set too large to list its cycles is reported whole."""
    graph = {m: _imports(m, mods, type_checking=False) for m in sorted(mods)}
    cycles: list[list[str]] = []
    tangles = []
    for component in _strongly_connected(graph):
        if len(component) < 2:
            continue
        found = _simple_cycles(graph, component, limit=1000)
        if found is None:
            tangles.append(f"{len(component)} modules import each other in circles: {', '.join(sorted(component))}")
        else:
            cycles.extend(found)
    cycles.sort(key=lambda c: (len(c), c))
    return [" → ".join(f"{m} (line {graph[m][n]})" for m, n in zip(c, c[1:] + c[:1])) + f" → {c[0]}"
            for c in cycles] + sorted(tangles)


def _strongly_connected(graph: dict[str, dict[str, int]]) -> list[set[str]]:
    """Tarjan's strongly connected components, iteratively (no recursion limit)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[set[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                out.append(component)
    return out


def _simple_cycles(graph: dict[str, dict[str, int]], component: set[str], limit: int) -> list[list[str]] | None:
    """The elementary cycles inside one strongly connected ``component``, each once (starting at
    its smallest module); None past ``limit`` of them."""
    cycles: list[list[str]] = []
    for start in sorted(component):
        allowed = {m for m in component if m >= start}
        path, todo = [start], [iter(sorted(t for t in graph[start] if t in allowed))]
        while todo:
            nxt = next(todo[-1], None)
            if nxt is None:
                todo.pop()
                path.pop()
            elif nxt == start:
                cycles.append(list(path))
                if len(cycles) > limit:
                    return None
            elif nxt not in path:
                path.append(nxt)
                todo.append(iter(sorted(t for t in graph[nxt] if t in allowed)))
    return cycles


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _class_privates(mods: dict[str, tuple[Path, bool]]) -> dict[str, set[tuple[str, str]]]:
    """private name → the (module, class) pairs whose class defines it: ``def _x``, a class-level
    ``_x = ...`` / ``_x: T``, or ``self._x = ...`` / ``cls._x = ...`` in one of its methods."""
    owners: dict[str, set[tuple[str, str]]] = {}
    for mod, (path, _) in mods.items():
        for cls in (n for n in ast.walk(_tree(path)) if isinstance(n, ast.ClassDef)):
            names: set[str] = set()
            for item in cls.body:
                if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    names.add(item.name)
                    if item.args.posonlyargs + item.args.args:
                        me = (item.args.posonlyargs + item.args.args)[0].arg
                        for node in ast.walk(item):
                            targets = node.targets if isinstance(node, ast.Assign) else \
                                [node.target] if isinstance(node, (ast.AnnAssign, ast.AugAssign)) else []
                            for target in targets:
                                for t in ast.walk(target):
                                    if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) \
                                            and t.value.id == me:
                                        names.add(t.attr)
                elif isinstance(item, ast.Assign):
                    names.update(t.id for t in item.targets if isinstance(t, ast.Name))
                elif isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                    names.add(item.target.id)
            for name in filter(_is_private, names):
                owners.setdefault(name, set()).add((mod, cls.name))
    return owners


def _dotted(node: ast.expr) -> str | None:
    """``a.b.c`` of a chain of names and attributes, else None."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    return ".".join([node.id, *reversed(parts)])


def _module_aliases(module: str, mods: dict[str, tuple[Path, bool]]) -> dict[str, str]:
    """Local name → the rig module it is bound to by an import in ``module`` (``import rig.x as y``,
    ``from rig import x``; a plain ``import rig.x`` binds ``rig``, whose chain then names rig.x)."""
    path, is_pkg = mods[module]
    aliases = {}
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.asname and a.name in mods:
                    aliases[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom):
            base = _from_target(module, is_pkg, node)
            for a in node.names:
                if f"{base}.{a.name}" in mods:
                    aliases[a.asname or a.name] = f"{base}.{a.name}"
    return aliases


def _private_uses(mods: dict[str, tuple[Path, bool]]) -> list[tuple[str, int, str, str, tuple[str, ...], bool]]:
    """(module, line, what, name, owning classes or () for a module's name, on ``self``) of every
    use of a private name outside its module: see :func:`private_reach_ins`."""
    owners = _class_privates(mods)
    found = []
    for mod in sorted(mods):
        path, is_pkg = mods[mod]
        aliases = _module_aliases(mod, mods)
        here = {name for name, who in owners.items() if any(m == mod for m, _ in who)}
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.ImportFrom):
                base = _from_target(mod, is_pkg, node)
                if _owning_module(base, mods) is not None:
                    found.extend((mod, node.lineno, f"from {base} import {a.name} (private to {base})", a.name,
                                  (), False) for a in node.names if _is_private(a.name))
            elif isinstance(node, ast.Attribute) and _is_private(node.attr):
                chain = _dotted(node.value)
                if chain is not None:
                    head, _, rest = chain.partition(".")
                    chain = ".".join(filter(None, (aliases.get(head, head), rest)))
                if chain in mods:
                    if chain != mod:
                        found.append((mod, node.lineno, f"{ast.unparse(node)} (private to {chain})", node.attr,
                                      (), False))
                elif node.attr in owners and node.attr not in here:
                    classes = tuple(f"{m}.{c}" for m, c in sorted(owners[node.attr]))
                    on_self = isinstance(node.value, ast.Name) and node.value.id == "self"
                    found.append((mod, node.lineno, f"{ast.unparse(node)} (private to {', '.join(classes)})",
                                  node.attr, classes, on_self))
    return found


def _exemptions(use: tuple[str, int, str, str, tuple[str, ...], bool], protected: Mapping[tuple[str, str], str],
                shared: Mapping[tuple[str, str, str], str]) -> set[tuple]:
    """The entries of ``protected`` and ``shared`` that exempt one use."""
    mod, _, _, name, classes, on_self = use
    return {(c, name) for c in classes if on_self and (c, name) in protected} | \
        {(mod, c, name) for c in classes if (mod, c, name) in shared}


def private_reach_ins(mods: dict[str, tuple[Path, bool]],
                      protected: Mapping[tuple[str, str], str] | None = None,
                      shared: Mapping[tuple[str, str, str], str] | None = None) -> list[tuple[str, int, str]]:
    """Every use of another module's private names, as (module, line, what: code and whose private):

    * ``from x import _name`` and ``x._name`` for a module x of ``mods``;
    * ``obj._name`` where ``_name`` is a private attribute or method of a class of ``mods`` and
      no class of the using module defines that name (a class's own module may use it on any
      instance, ``self`` and ``cls`` included). Dunders are no private names.

    Exempt: ``self._name`` of a ``(class, _name)`` in ``protected`` (a base class's hook for its
    subclasses), and any ``obj._name`` of a ``(module, class, _name)`` in ``shared``, in that module.
    The owner of a name several classes define is not known from the source alone: the use is
    exempt when one of them exempts it."""
    protected, shared = protected or {}, shared or {}
    return sorted(use[:3] for use in _private_uses(mods) if not _exemptions(use, protected, shared))


def test_the_module_map_is_complete() -> None:
    mods = _rig_modules()
    assert {"rig.plant", "rig.drivers.system", "rig.sim_device.plant", "rig.runner"} <= set(mods)
    assert any(t == "rig.plant" for _, t in _edges())          # the walk sees imports at all


def test_the_neutral_modules_import_nothing_of_rig() -> None:
    bad = [(m, t) for m, t in _edges() if _side(m) in NEUTRAL and _side(t) not in NEUTRAL]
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
    assert not any(t == "rig.sim_device.plant" and m in ("rig.config.schema", "rig.control.model") for m, t in found)


def test_rig_has_no_import_cycle() -> None:
    cycles = import_cycles(_rig_modules())
    if cycles:
        pytest.fail("import cycles, shortest first:\n" + "\n".join(cycles), pytrace=False)


def test_no_rig_module_uses_another_modules_private_names() -> None:
    found = private_reach_ins(_rig_modules(), PROTECTED, SHARED)
    if found:
        pytest.fail("private names used outside their module:\n" + "\n".join(
            f"{mod}:{line}: {what}" for mod, line, what in found), pytrace=False)


def test_every_exemption_is_needed() -> None:
    """The allow-lists stay exact: an entry no use needs any more goes."""
    needed = set().union(*(_exemptions(use, PROTECTED, SHARED) for use in _private_uses(_rig_modules())))
    assert needed == set(PROTECTED) | set(SHARED), sorted((set(PROTECTED) | set(SHARED)) - needed)


def _plant(root: Path, files: dict[str, str]) -> dict[str, tuple[Path, bool]]:
    """A synthetic package ``rig`` under ``root`` from {relative path: source}, mapped as rig's are."""
    for rel, text in files.items():
        path = root / "rig" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    return _modules({"rig": root / "rig"})


def test_the_cycle_check_reports_planted_cycles_shortest_first(tmp_path: Path) -> None:
    mods = _plant(tmp_path, {
        "__init__.py": "",
        "a.py": "import rig.b\n",
        "b.py": "def f():\n    from rig import a   # lazy: still a cycle\n",
        "c.py": "from rig.d import THING\n",
        "d.py": "import rig.e\nTHING = 1\n",
        "e.py": "from rig import c\n",
        "pkg/__init__.py": "from rig.pkg import sub\n",
        "pkg/sub.py": "from rig.pkg import NAME\n",      # NAME is no module: the package is imported
        "t1.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import rig.t2\nelse:\n    pass\n",
        "t2.py": "import rig.t1\n",
        "x.py": "from rig import y\n",
        "y.py": "Y = 1\n",
    })
    assert import_cycles(mods) == [
        "rig.a (line 1) → rig.b (line 2) → rig.a",
        "rig.pkg (line 1) → rig.pkg.sub (line 1) → rig.pkg",
        "rig.c (line 1) → rig.d (line 1) → rig.e (line 1) → rig.c",
    ]


def test_the_private_check_reports_planted_reach_ins(tmp_path: Path) -> None:
    mods = _plant(tmp_path, {
        "__init__.py": "",
        "owner.py": (
            "class Thing:\n"
            "    _level = 0\n"
            "    def __init__(self):\n"
            "        self._state = 1\n"
            "        self.public = 2\n"
            "    def _step(self):\n"
            "        return self._state + self.__class__.__name__.__len__()\n"
            "    def same(self, other):\n"
            "        return other._state            # its own module: fine\n"
            "class Base:\n"
            "    def _hook(self):\n"
            "        pass\n"
            "def _helper():\n"
            "    pass\n"),
        "user.py": (
            "import rig.owner as o\n"
            "from rig.owner import Thing, _helper\n"
            "def f(t):\n"
            "    t.public\n"
            "    t.__dict__\n"
            "    t._replace()                   # no rig class defines it\n"
            "    o._helper()\n"
            "    return t._state, t._step(), Thing._level\n"
            "class Sub(o.Base):\n"
            "    def g(self, other):\n"
            "        self._hook()\n"
            "        other._hook()\n"),
    })
    found = private_reach_ins(mods)
    assert [(m, line) for m, line, _ in found] == [("rig.user", n) for n in (2, 7, 8, 8, 8, 11, 12)]
    assert found[0][2] == "from rig.owner import _helper (private to rig.owner)"
    assert found[1][2] == "o._helper (private to rig.owner)"
    assert {what for _, _, what in found[2:5]} == {"t._state (private to rig.owner.Thing)",
                                                   "t._step (private to rig.owner.Thing)",
                                                   "Thing._level (private to rig.owner.Thing)"}
    # a protected hook passes on self only; a shared entry passes in its module only
    protected = {("rig.owner.Base", "_hook"): "planted"}
    assert [line for _, line, _ in private_reach_ins(mods, protected)] == [2, 7, 8, 8, 8, 12]
    shared = {("rig.user", "rig.owner.Thing", "_state"): "planted"}
    assert [line for _, line, _ in private_reach_ins(mods, protected, shared)] == [2, 7, 8, 8, 12]


def test_a_tangle_too_large_to_list_is_reported_whole(tmp_path: Path) -> None:
    """Seven modules each importing the six others hold 2,365 cycles: named as one set, beside a listed cycle."""
    names = [f"m{i}" for i in range(7)]
    files = {f"{n}.py": "".join(f"import rig.{o}\n" for o in names if o != n) for n in names}
    mods = _plant(tmp_path, {"__init__.py": "", "a.py": "import rig.b\n", "b.py": "import rig.a\n", **files})
    assert import_cycles(mods) == ["rig.a (line 1) → rig.b (line 1) → rig.a",
                                   "7 modules import each other in circles: " + ", ".join(f"rig.{n}" for n in names)]
