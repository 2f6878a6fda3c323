"""Running a planned sweep: skip what an earlier run of it finished, run the rest on an engine,
write results.csv (+ .parquet), timings.csv and summary.md in plan order."""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from rig.config.files import ConfigFiles
from rig.sweep.engines import Batch, Job, LocalEngine
from rig.sweep.metrics import CRASHED_EXIT, METRICS, crashed_metrics, refused_metrics, run_metrics
from rig.sweep.plan import PlannedRun, Task
from rig.sweep.progress import Progress
from rig.sweep.spec import SweepSpec
from rig.sweep.store import RunStore, columns, write_csv, write_parquet
from rig.sweep.summary import write_summary


def run_tasks(tasks: Sequence[Task], job: Job, engine: Any = None,
              progress: Progress | None = None) -> dict[str, tuple[Any, float]]:
    """run_id → (outcome, wall s) for every task, whatever order the engine finishes them in."""
    out: dict[str, tuple[Any, float]] = {}

    def on_batch(batch: Batch) -> None:
        for run_id, outcome, wall in batch:
            out[run_id] = (outcome, wall)
        if progress is not None:
            progress.update(len(batch))

    (engine or LocalEngine()).run(job, list(tasks), on_batch)
    if progress is not None:
        progress.close()
    return out


@dataclass
class SweepReport:
    results: Path
    summary: Path | str      # the file, or why it could not be written
    rows: int
    ran: int
    resumed: int
    refused: int
    failed: int          # runs that stopped before the end or crashed
    wall_s: float
    parquet: str


def run_sweep(spec: SweepSpec, runs: list[PlannedRun], files: ConfigFiles, out_dir: Path, engine: Any,
              source: str, show_progress: bool = True) -> SweepReport:
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    store = RunStore(out_dir)
    todo = [r.task for r in runs if r.task is not None and r.task.key not in store.done]
    keys = {t.run_id: t.key for t in todo}
    fresh: dict[str, tuple[dict, float]] = {}
    progress = Progress(len(todo)) if show_progress and todo else None

    def on_batch(batch: Batch) -> None:
        # crashed runs are not logged as finished: a rerun tries them again
        store.add({"key": keys[rid], "run_id": rid, "metrics": m, "wall_s": w} for rid, m, w in batch
                  if m["exit_code"] != CRASHED_EXIT)
        for rid, m, w in batch:
            fresh[rid] = (m, w)
        if progress is not None:
            progress.update(len(batch))

    log_dir = str((out_dir / "sessions").resolve()) if spec.log else None
    if log_dir:
        Path(log_dir).mkdir(exist_ok=True)
    try:
        if todo:
            engine.run(Job(files, run_metrics, log_dir, crashed_metrics), todo, on_batch)
    finally:
        if progress is not None:
            progress.close()

    value_cols = spec.axes + (["repeat", "seed"] if spec.repeat > 1 else [])
    table, timings, summary_rows = [], [], []
    failed = 0
    for r in runs:
        if r.task is None:
            metrics, wall, status = refused_metrics(r.refused), None, "refused"
        elif r.run_id in fresh:
            (metrics, wall), status = fresh[r.run_id], "ran"
        else:
            rec = store.done[r.task.key]
            metrics, wall, status = rec["metrics"], rec.get("wall_s"), "resumed"
        failed += r.task is not None and metrics["exit_code"] != 0
        table.append([r.run_id] + [r.values.get(c) for c in value_cols] + [metrics.get(m) for m in METRICS])
        timings.append([r.run_id, status, wall])
        summary_rows.append({"run_id": r.run_id, "values": r.values, "scheme": r.scheme, "metrics": metrics})
    header = columns(value_cols)
    write_csv(out_dir / "results.csv", header, table)
    parquet = write_parquet(out_dir / "results.parquet", header, table)
    write_csv(out_dir / "timings.csv", ["run_id", "status", "wall_s"], timings)
    n_refused = sum(r.task is None for r in runs)
    wall = time.perf_counter() - t0
    try:
        summary: Path | str = write_summary(
            out_dir, spec, source, summary_rows,
            {"ran": len(fresh), "resumed": len(runs) - n_refused - len(fresh), "out": out_dir,
             "engine": engine.name, "jobs": getattr(engine, "jobs", None) or "all", "wall_s": wall})
    except Exception as exc:     # noqa: BLE001 - results.csv is written; say what failed, do not lose it
        summary = f"summary.md NOT written ({type(exc).__name__}: {exc})"
    return SweepReport(out_dir / "results.csv", summary, len(runs), len(fresh), len(runs) - n_refused - len(fresh),
                       n_refused, failed, wall, parquet)
