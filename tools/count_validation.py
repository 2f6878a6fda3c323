"""Lines of hand-written config validation (issue 22, "Why" 3), one rule for before and after.

Counted, with ``end_lineno - lineno + 1`` of each node (as /work/scripts/count_validation.py did):
* every ``validate`` and ``__post_init__`` method of a class (the rules written by hand);
* the loader's and the override walker's own functions, by file (the old names and the new ones);
* module-level constraint helpers: assignments whose value builds a pydantic ``Field(...)``
  (``Gain = Annotated[float, Field(ge=0, le=1e6)]``), and the error-wording tables of the loader.
Fields declared inline (``period: Annotated[float, Field(ge=1e-5)] = 0.001``) are declarations,
not code, and are not counted, as the plain ``period: float = 0.001`` was not.

    python tools/count_validation.py ROOT        # ROOT: a checkout (main, or a branch's worktree)
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

# file (relative to the checkout, old or new layout) -> top-level function/class/assignment names
SPEC = {
    "drivers/strict_config.py": ("_hints", "_type_name", "_convert", "load_dataclass", "load_file",
                                 "defaulted_fields", "only_section"),
    "config_io/strict_yaml.py": ("_hints", "_type_name", "_convert", "load_dataclass", "load_file",
                                 "defaulted_fields", "only_section", "_adapter", "_plain", "_problem",
                                 "_is_tag", "_field", "_config_error", "revalidate", "_EXPECTED", "_BOUNDS",
                                 "_TYPE_TAGS", "STRICT", "_UNKNOWN", "_WORDS", "_BARE", "_tag", "_TAG"),
    "rig/overrides.py": ("_schemas", "_hints", "_unwrap", "resolve_path", "_Section", "_first_field", "Target"),
    "rig/config/overrides.py": ("_schemas", "_hints", "_unwrap", "resolve_path", "_Section", "_first_field",
                                "Target", "_SECTIONS", "_schema", "_deref", "_section"),
    "drivers/cia402_config.py": ("load_motor",),
    "drivers/profiles/cia402/config.py": ("load_motor",),
    "rig/sensing/registry.py": ("_load",),
    "rig/config/schema.py": ("SchemeName",),
}
SKIP = (".venv", "tests", "tools", "benchmarks", "build")


def _names(node: ast.stmt) -> list[str]:
    if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
        return [node.name]
    if isinstance(node, ast.Assign):
        return [t.id for t in node.targets if isinstance(t, ast.Name)]
    if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
        return [node.target.id]
    return []


def _builds_field(node: ast.stmt) -> bool:
    value = getattr(node, "value", None)
    return value is not None and any(isinstance(n, ast.Call) and getattr(n.func, "id", "") == "Field"
                                     for n in ast.walk(value))


def count(root: Path) -> list[tuple[int, str]]:
    rows = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        if any(part in SKIP for part in rel.parts):
            continue
        tree = ast.parse(path.read_text())
        wanted = SPEC.get(rel.as_posix(), ())
        for node in tree.body:
            n = node.end_lineno - node.lineno + 1
            names = _names(node)
            if any(name in wanted for name in names):
                rows.append((n, f"{rel}:{names[0]}"))
            elif isinstance(node, (ast.Assign, ast.AnnAssign)) and _builds_field(node):
                rows.append((n, f"{rel}:{names[0] if names else '?'} (constraint)"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                for item in node.body:
                    if isinstance(item, ast.FunctionDef) and item.name in ("validate", "__post_init__"):
                        rows.append((item.end_lineno - item.lineno + 1, f"{rel}:{node.name}.{item.name}"))
    return rows


if __name__ == "__main__":
    rows = count(Path(sys.argv[1] if len(sys.argv) > 1 else "."))
    for n, what in rows:
        print(f"{n:5d} {what}")
    print(f"{sum(n for n, _ in rows):5d} total")
