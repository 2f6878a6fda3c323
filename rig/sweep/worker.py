"""Runs a batch of sweep tasks in this process: imports and config parsing are paid once per
worker, then each run is `rig.runner.run` in lockstep (no subprocess per run)."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Sequence

from ..config import RigConfig, load_config
from ..loop import ControlLoop, RunResult
from ..overrides import ConfigFiles
from ..runner import rig_bus, run
from .plan import Task

Evaluate = Callable[[RigConfig, RunResult, Task], Any]
OnCrash = Callable[[Task, BaseException], Any]


def run_batch(files: ConfigFiles, tasks: Sequence[Task], evaluate: Evaluate, log_dir: str | None = None,
              on_crash: OnCrash | None = None) -> list[tuple[str, Any, float]]:
    """(run_id, evaluate(cfg, result, task), wall seconds) per task, in order.

    ``on_crash`` None: an exception in a run propagates (the batch fails); else it turns the
    exception into that run's outcome, so one broken point does not lose the sweep.
    """
    out = []
    for task in tasks:
        t0 = time.perf_counter()
        try:
            cfg = load_config(files=files, overrides=task.overrides)
            result = run(cfg) if log_dir is None else logged_run(cfg, Path(log_dir) / f"{task.run_id}.mcap", task)
            outcome = evaluate(cfg, result, task)
        except Exception as exc:         # noqa: BLE001 - recorded as the run's outcome, see on_crash
            if on_crash is None:
                raise
            outcome = on_crash(task, exc)
        out.append((task.run_id, outcome, time.perf_counter() - t0))
    return out


def logged_run(cfg: RigConfig, path: Path, task: Task) -> RunResult:
    """A run with its MCAP session (the sweep's overrides recorded as the session's ``set``)."""
    from ..session.writer import SessionWriter
    writer = SessionWriter(path, cfg, settings=task.overrides, argv=["rig", "sweep", task.run_id])
    try:
        with rig_bus(cfg, None) as bus:
            loop = ControlLoop(cfg, bus, writer)
            writer.attach(loop.records)
            result = loop.run()
        writer.set_result(result)
    finally:
        writer.close()
    return result
