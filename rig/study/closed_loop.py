"""Table 3 and the sweeps: lockstep runs of the full rig (loop, CAN frames, simulated device).

The study's closed-loop runs are sweeps (rig.sweep): each table is a SweepSpec (fixed values
and a grid), planned and run on the sweep engine's batched worker pool like `rig sweep`, with
this module's evaluator, which keeps what the study's tables need (clamping and feedback
voltage in the window, the error array for Fig. 8).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.config.load import RigConfig
from rig.config.schema import DEFAULT_CONFIG_DIR
from rig.control.loop import RunResult
from rig.control.model import closed_loop_poles, lqr_gains
from rig.config.files import ConfigFiles
from rig.analysis.stats import steady_state
from rig.sweep.engines import Job, LocalEngine
from rig.sweep.execute import run_tasks
from rig.sweep.plan import Task, plan
from rig.sweep.spec import SweepSpec


@dataclass(frozen=True)
class StudySweep:
    """One table's runs: a sweep, and whether to keep each run's steady-state error (Fig. 8)."""

    name: str
    spec: SweepSpec
    keep_error: bool = False


@dataclass(frozen=True)
class RunOutcome:
    label: str
    scheme: str
    exit_code: int
    reason: str
    pp_true: float              # % of reference pp, error against the simulator's true angle
    pp_encoder: float           # % of reference pp, error against the encoder reading
    rms_true: float             # rad
    clamped_steady: int         # ticks at the voltage limit inside the steady-state window
    peak_feedback_v: float      # max |V_a - V_d| in the window, V
    cycles: int                 # reference cycles in the window
    wall_s: float
    error_true: np.ndarray | None = None


def outcome(cfg: RigConfig, result: RunResult, task: Task) -> RunOutcome:
    """The study's evaluator (runs in the sweep's workers); ``task.tag`` True keeps the error array."""
    c = cfg.control
    rec = result.records
    T = c.loop.period
    ss = steady_state(rec, c.loop.settle_time, c.trajectory.frequency, T, c.trajectory.amplitude)
    window, st, se = ss.window, ss.true, ss.encoder
    nan = float("nan")
    e_true = (rec["theta_d"] - rec["theta_true"])[window]
    v_a, v_d = rec["v_a"][window], rec["v_d"][window]
    lim = c.safety.voltage_limit
    n = window.stop - window.start
    return RunOutcome(
        label=task.run_id, scheme=c.sensing.scheme, exit_code=result.exit_code, reason=result.reason,
        pp_true=st.pp_percent if st else nan, pp_encoder=se.pp_percent if se else nan,
        rms_true=st.rms if st else nan,
        clamped_steady=int(np.count_nonzero(np.abs(v_a) >= lim)) if n else 0,
        peak_feedback_v=float(np.max(np.abs(v_a - v_d))) if n else nan,
        cycles=ss.cycles, wall_s=result.wall_time,
        error_true=e_true.copy() if task.tag and np.all(np.isfinite(e_true)) else None)


def run_sweeps(config_dir: Path | None, sweeps: list[StudySweep], jobs: int | None = None
               ) -> dict[str, list[tuple[dict[str, Any], RunOutcome]]]:
    """Every sweep's (swept values, outcome) in plan order; all runs share one worker pool.

    Raises ValueError (before any run) for a bad sweep or a point the config checks refuse:
    the study's own grids must all be runnable.
    """
    files = ConfigFiles.read(config_dir if config_dir is not None else DEFAULT_CONFIG_DIR)
    planned = {}
    tasks = []
    for sw in sweeps:
        # allow_unstable: the study shows what an unstable design does (e.g. a 25 Hz filter)
        # the paper's runs start from rest at t = 0: no bring-up direction check (a bench's step)
        spec = dataclasses.replace(sw.spec, fixed={"direction_check.enabled": False, **sw.spec.fixed})
        runs = plan(spec, files, f"study sweep {sw.name}", tag=sw.keep_error, allow_unstable=True)
        for r in runs:
            if r.task is None:
                raise ValueError(f"{sw.name} {r.values}: {r.refused}")
        runs = [dataclasses.replace(r, task=dataclasses.replace(r.task, run_id=f"{sw.name}/{r.run_id}"))
                for r in runs]
        planned[sw.name] = runs
        tasks += [r.task for r in runs]
    done = run_tasks(tasks, Job(files, outcome), LocalEngine(jobs))
    return {name: [(r.values, done[r.task.run_id][0]) for r in runs] for name, runs in planned.items()}


@dataclass(frozen=True)
class GainDesign:
    max_angle_error: float
    gains: tuple[float, float]
    poles: tuple[complex, ...]


def design_gains(cfg: RigConfig, max_angle_error: float) -> GainDesign:
    """`rig gains` with another Bryson angle weight (the other two from control.yaml)."""
    cc, T = cfg.control.controller, cfg.control.loop.period
    k = lqr_gains(cfg.plant, T, 1.0 / max_angle_error ** 2, 1.0 / cc.max_velocity_error ** 2,
                  1.0 / cc.max_feedback_voltage ** 2)
    k = (round(k[0], 2), round(k[1], 3))
    return GainDesign(max_angle_error, k, tuple(complex(p) for p in closed_loop_poles(cfg.plant, T, k)))
