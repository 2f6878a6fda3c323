"""A sweep's output directory: the resume log of finished runs and the result files.

``runs.jsonl`` gets one line per finished run as its batch comes back, keyed on the hash of
the run's resolved config; a rerun over the same directory skips every run whose key is
there. results.csv is rewritten from it in plan order, so it is byte-identical however the
runs were split, scheduled or resumed; wall times go to timings.csv only.
"""
from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Iterable

from rig.output import write_file, write_text
from rig.sweep.metrics import METRICS

RUNS_LOG = "runs.jsonl"


class RunStore:
    def __init__(self, out_dir: Path) -> None:
        self.dir = out_dir
        self.path = out_dir / RUNS_LOG
        self.done: dict[str, dict[str, Any]] = {}
        if self.path.exists():
            for line in self.path.read_text(encoding="utf-8").splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:       # a torn last line of an interrupted sweep
                    continue
                if isinstance(rec, dict) and "key" in rec and "metrics" in rec:
                    self.done[rec["key"]] = rec

    def add(self, records: Iterable[dict[str, Any]]) -> None:
        lines = []
        for rec in records:
            self.done[rec["key"]] = rec
            lines.append(json.dumps(rec, sort_keys=True) + "\n")
        with open(self.path, "a", encoding="utf-8") as f:
            f.writelines(lines)
            f.flush()


def cell(value: Any) -> str:
    """One CSV cell, the same for the same value on any machine (floats: shortest round-trip repr)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    if isinstance(value, (list, tuple)):
        return json.dumps(list(value))
    return str(value)


def columns(value_columns: list[str]) -> list[str]:
    return ["run_id", *value_columns, *METRICS]


def write_csv(path: Path, header: list[str], rows: list[list[Any]]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows([cell(v) for v in row] for row in rows)
    # rewritten from the journal on every run over the folder (rig sweep checked the folder first)
    write_text(path, buf.getvalue(), "--out", force=True)


def write_parquet(path: Path, header: list[str], rows: list[list[Any]]) -> str:
    """results.parquet if pyarrow is installed; returns what happened, for the summary."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return "results.parquet not written (pyarrow is not installed: pip install 'rig[parquet]')"
    cols = {}
    for i, name in enumerate(header):
        values = [r[i] for r in rows]
        try:
            cols[name] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):        # mixed types in one column: as text
            cols[name] = pa.array([cell(v) for v in values])
    with write_file(path, "--out", force=True) as f:
        pq.write_table(pa.table(cols), f)
    return f"written {path.name}"
