"""docs/faults.md names real tests; and no module turns data into code."""
from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_test_named_in_faults_doc_exists() -> None:
    text = (ROOT / "docs" / "faults.md").read_text(encoding="utf-8")
    refs = re.findall(r"`(tests/[\w/]+\.py)::(\w+)`", text)
    assert len(refs) > 25
    for path, name in refs:
        tree = ast.parse((ROOT / path).read_text(encoding="utf-8"))
        names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
        assert name in names, f"docs/faults.md names {path}::{name}, which does not exist"


def test_nothing_loads_code_from_data() -> None:
    """Configs and session files are data: no yaml.load/unsafe_load/full_load, pickle, eval, exec."""
    banned_attrs = {("yaml", "load"), ("yaml", "unsafe_load"), ("yaml", "full_load"), ("yaml", "load_all"),
                    ("pickle", "load"), ("pickle", "loads"), ("marshal", "loads")}
    offenders = []
    for pkg in ("rig", "drivers", "sim_device", "configs", "tools"):
        for path in (ROOT / pkg).rglob("*.py"):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                if isinstance(node, ast.Call):
                    f = node.func
                    if isinstance(f, ast.Name) and f.id in ("eval", "exec"):
                        offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} {f.id}()")
                    if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) \
                            and (f.value.id, f.attr) in banned_attrs:
                        offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} {f.value.id}.{f.attr}()")
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                    offenders += [f"{path.relative_to(ROOT)}:{node.lineno} import {m}" for m in mods
                                  if m.split(".")[0] in ("pickle", "marshal", "shelve")]
    assert offenders == []
