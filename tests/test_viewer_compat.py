"""The live channels' JSON schemas are ones Foxglove-protocol viewers can read, and the Lichtblick
layout is the shipped Foxglove layout in Lichtblick's form.

The viewers (Lichtblick, and Foxglove's open-source mcap-support it forked) turn a jsonschema into
their datatypes with parseJsonSchema, which throws on any form it does not know, and then drops the
WHOLE channel ("Failed to parse channel schema"): no panel can plot any of its fields. `readable`
below accepts exactly the forms that function accepts (Lichtblick v1.24.3,
packages/mcap-support/src/parseJsonSchema.ts).
"""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

import pytest

from rig.session import live

ROOT = Path(__file__).resolve().parents[1]
SCALARS = ("boolean", "number", "integer")


def readable(schema: dict[str, Any], where: str) -> list[str]:
    """Where parseJsonSchema would throw for this object schema (empty: it reads it)."""
    if schema.get("type") != "object":
        return [f"{where}: type {schema.get('type')!r}, not 'object'"]
    problems = []
    for name, field in (schema.get("properties") or {}).items():
        at = f"{where}.{name}"
        if isinstance(field.get("oneOf"), list):
            if not all(isinstance(alt.get("const"), (int, float)) for alt in field["oneOf"]):
                problems.append(f"{at}: oneOf alternatives must be numeric consts")
            continue
        kind = field.get("type")
        if kind in SCALARS or (kind == "string" and field.get("contentEncoding") in (None, "base64")):
            continue
        if kind == "object":
            problems += readable(field, at)
        elif kind == "array":
            item = field.get("items") or {}
            ikind = item.get("type")
            if ikind == "object":
                problems += readable(item, at + "[]")
            elif not (ikind in SCALARS or (ikind == "string" and "contentEncoding" not in item)):
                problems.append(f"{at}[]: unsupported item type {ikind!r}")
        else:
            problems.append(f"{at}: unsupported type {kind!r}")
    return problems


@pytest.mark.parametrize("name", ["STATE_SCHEMA", "TIMING_SCHEMA", "FRAME_SCHEMA", "EVENT_SCHEMA", "LOG_SCHEMA"])
def test_every_live_schema_is_readable_by_the_viewers(name):
    assert readable(getattr(live, name), name) == []


def test_the_check_refuses_what_the_viewers_refuse():
    nullable = {"type": "object", "properties": {"x": {"type": ["number", "null"]},
                                                 "a": {"type": "array", "items": {"type": ["number", "null"]}},
                                                 "s": {"type": "string", "contentEncoding": "gzip"}}}
    assert len(readable(nullable, "S")) == 3


def test_the_lichtblick_layout_is_the_foxglove_layout_in_lichtblicks_form():
    spec = importlib.util.spec_from_file_location("foxglove_screenshot", ROOT / "tools" / "foxglove_screenshot.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    foxglove = json.loads((ROOT / "docs" / "foxglove" / "rig-layout.json").read_text())
    lichtblick = json.loads((ROOT / "docs" / "foxglove" / "rig-layout.lichtblick.json").read_text())
    assert lichtblick == tool.lichtblick_layout(foxglove)     # regenerate: tools/foxglove_screenshot.py --write-layout
    titles = {cfg.get("lichtblickPanelTitle") for cfg in lichtblick["configById"].values()}
    assert None not in titles and not any("foxglovePanelTitle" in c for c in lichtblick["configById"].values())
