"""What results.csv records of one run, from its tick records through rig.analysis.stats (the same
steady-state window and error figures as `rig run`'s summary and `rig report`)."""
from __future__ import annotations

from typing import Any

from rig.config.load import RigConfig
from rig.control.loop import RunResult
from rig.analysis.stats import steady_state

# results.csv's metric columns, after run_id and the swept values
METRICS = ("pp_encoder_pct", "pp_true_pct", "rms_encoder_rad", "rms_true_rad", "clamped_ticks", "lost_frames",
           "cycles", "exit_code", "reason")
REFUSED_EXIT = 2     # exit code of a point the config checks refused (as `rig run` would exit)
CRASHED_EXIT = 3     # a run that raised: a bug, recorded instead of losing the sweep


def run_metrics(cfg: RigConfig, result: RunResult, task: Any = None) -> dict[str, Any]:
    """A row's metric columns (plain data: it goes to results.csv and the resume store)."""
    c = cfg.control
    ss = steady_state(result.records, c.loop.settle_time, c.trajectory.frequency, c.loop.period,
                      c.trajectory.amplitude)
    enc, true = ss.encoder, ss.true
    return {"pp_encoder_pct": enc.pp_percent if enc else None, "pp_true_pct": true.pp_percent if true else None,
            "rms_encoder_rad": enc.rms if enc else None, "rms_true_rad": true.rms if true else None,
            "clamped_ticks": result.counters.voltage_clamped, "lost_frames": result.counters.missed_samples,
            "cycles": ss.cycles, "exit_code": result.exit_code,
            "reason": result.reason}


def refused_metrics(reason: str) -> dict[str, Any]:
    return {name: None for name in METRICS} | {"exit_code": REFUSED_EXIT, "reason": f"refused: {reason}"}


def crashed_metrics(task: Any, exc: BaseException) -> dict[str, Any]:
    return {name: None for name in METRICS} | {"exit_code": CRASHED_EXIT,
                                                "reason": f"crashed: {type(exc).__name__}: {exc}"}
