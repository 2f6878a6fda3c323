"""Table 3 and the sweeps: lockstep runs of the full rig (loop, CAN frames, simulated device).

Each run is ``rig.runner.run`` on a config with some fields replaced, in lockstep so it is
deterministic; runs go to a small process pool (a run is CPU-bound Python, so processes are
what uses both cores).  Workers load the config directory themselves: a resolved RigConfig
holds struct codecs that do not pickle.
"""
from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import RigConfig, load_config
from ..model import closed_loop_poles, lqr_gains
from ..runner import run
from ..stats import error_stats, steady_state_slice


@dataclass(frozen=True)
class RunSpec:
    """One lockstep run: the scheme plus control.yaml fields to replace, by section."""

    label: str
    scheme: str
    duration: float
    overrides: dict[str, dict[str, object]] = field(default_factory=dict)
    keep_error: bool = False          # return the steady-state error array (for Fig. 8)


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


def spec_config(base: RigConfig, spec: RunSpec) -> RigConfig:
    sections = {k: dict(v) for k, v in spec.overrides.items()}
    sections.setdefault("loop", {}).update({"clock": "sim", "duration": spec.duration})
    sections.setdefault("sensing", {})["scheme"] = spec.scheme
    return base.replace(**sections)


def evaluate(cfg: RigConfig, spec: RunSpec) -> RunOutcome:
    """Run one spec in this process."""
    result = run(cfg)
    c = cfg.control
    rec = result.records
    T = c.loop.period
    window = steady_state_slice(rec["t"], c.loop.settle_time, c.trajectory.frequency, T)
    amp = c.trajectory.amplitude
    nan = float("nan")
    e_true = (rec["theta_d"] - rec["theta_true"])[window]
    st = error_stats(rec["theta_d"] - rec["theta_true"], window, amp)
    se = error_stats(rec["error"], window, amp)
    v_a, v_d = rec["v_a"][window], rec["v_d"][window]
    lim = c.safety.voltage_limit
    n = window.stop - window.start
    return RunOutcome(
        label=spec.label, scheme=spec.scheme, exit_code=result.exit_code, reason=result.reason,
        pp_true=st.pp_percent if st else nan, pp_encoder=se.pp_percent if se else nan,
        rms_true=st.rms if st else nan,
        clamped_steady=int(np.count_nonzero(np.abs(v_a) >= lim)) if n else 0,
        peak_feedback_v=float(np.max(np.abs(v_a - v_d))) if n else nan,
        cycles=round(n * T * c.trajectory.frequency), wall_s=result.wall_time,
        error_true=e_true.copy() if spec.keep_error and np.all(np.isfinite(e_true)) else None)


def _worker(config_dir: str | None, spec: RunSpec) -> RunOutcome:
    return evaluate(spec_config(load_config(config_dir), spec), spec)


def run_specs(config_dir: Path | None, specs: list[RunSpec], jobs: int | None = None) -> list[RunOutcome]:
    """All specs, in order; ``jobs`` processes (default: the CPU count, at most the number of runs)."""
    base = load_config(config_dir)
    for spec in specs:                       # bad overrides fail here, before any run starts
        spec_config(base, spec)
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(specs)))
    cdir = str(config_dir) if config_dir is not None else None
    if jobs == 1:
        return [evaluate(spec_config(base, s), s) for s in specs]
    # longest first keeps both workers busy to the end
    order = sorted(range(len(specs)), key=lambda i: -specs[i].duration)
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {i: pool.submit(_worker, cdir, specs[i]) for i in order}
        return [futures[i].result() for i in range(len(specs))]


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
