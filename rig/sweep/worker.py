"""Runs a batch of sweep tasks in this process: imports and config parsing are paid once per
worker, then each run is `rig.runner.run` in lockstep (no subprocess per run)."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Sequence

from rig.config.load import RigConfig, load_config
from rig.control.loop import ControlLoop, RunResult
from rig.config.files import ConfigFiles
from rig.runner import rig_bus, run
from rig.sweep.plan import Task

Evaluate = Callable[[RigConfig, RunResult, Task], Any]
OnCrash = Callable[[Task, BaseException], Any]


def run_batch(files: ConfigFiles, tasks: Sequence[Task], evaluate: Evaluate, log_dir: str | None = None,
              on_crash: OnCrash | None = None) -> list[tuple[str, Any, float]]:
    """(run_id, evaluate(cfg, result, task), wall seconds) per task, in order.

    ``on_crash`` None: an exception in a run propagates (the batch fails); else it turns the
    exception into that run's outcome, so one broken point does not lose the sweep.
    """
    out = []
    # one BLAS thread (as the rig CLI sets for its own processes): a Ray worker did not start from
    # it, and BLAS threads spinning after each run's small designs take a core from the other worker
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1, user_api="blas"):
        for task in tasks:
            out.append(_one(files, task, evaluate, log_dir, on_crash))
    return out


def _one(files: ConfigFiles, task: Task, evaluate: Evaluate, log_dir: str | None,
         on_crash: OnCrash | None) -> tuple[str, Any, float]:
    """One run: (run_id, outcome, wall seconds)."""
    t0 = time.perf_counter()
    try:
        cfg = load_config(files=files, overrides=task.overrides)
        result = run(cfg) if log_dir is None else logged_run(cfg, Path(log_dir) / f"{task.run_id}.mcap", task)
        outcome = evaluate(cfg, result, task)
    except Exception as exc:         # noqa: BLE001 - recorded as the run's outcome, see on_crash
        if on_crash is None:
            raise
        outcome = on_crash(task, exc)
    return task.run_id, outcome, time.perf_counter() - t0


def logged_run(cfg: RigConfig, path: Path, task: Task) -> RunResult:
    """A run with its MCAP session (the sweep's overrides recorded as the session's ``set``)."""
    from rig.session.writer import SessionWriter
    # force: the sweep's own sessions/ folder (rig sweep checked it); a resumed run replaces what an
    # interrupted attempt at the same run left
    writer = SessionWriter(path, cfg, settings=task.overrides, argv=["rig", "sweep", task.run_id], force=True)
    try:
        with rig_bus(cfg, None) as bus:
            loop = ControlLoop(cfg, bus, writer)
            writer.attach(loop.records)
            result = loop.run()
        writer.set_result(result)
    finally:
        writer.close()
    return result
