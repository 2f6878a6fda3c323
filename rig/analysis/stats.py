"""Figures of merit of a run, computed from its tick records only (so logged sessions
reproduce them exactly).

Steady-state window: the run's last whole number of reference periods that start at or
after ``settle_time`` (default 2 s, several closed-loop time constants). Peak-to-peak error
in % of the reference's peak-to-peak is the paper's measure (Tables 2–4).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class ErrorStats:
    pp_percent: float        # (max e − min e) / (2·amplitude) · 100 over the window
    rms: float               # rad
    samples: int


@dataclass(frozen=True)
class TimingStats:
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_max_us: float
    latency_p50_us: float
    latency_p99_us: float
    latency_max_us: float


def overrun(lateness, latency, period: float):
    """The missed-deadline rule: s by which a tick's command went out after the next tick was
    due (positive: missed). Tick start − ideal start, plus SYNC → command, minus T; works on
    floats (the loop) and on arrays (reports of logged sessions)."""
    return lateness + latency - period


@dataclass(frozen=True)
class SyncJitter:
    mean_us: float            # mean period between SYNCs as received
    p50_us: float             # |period − T| percentiles
    p99_us: float
    max_us: float
    periods: int


def sync_period_jitter(stamps: np.ndarray, period: float) -> SyncJitter | None:
    """The SYNC period as seen on the bus, from the SYNCs' receive timestamps (kernel SYNC)."""
    s = np.asarray(stamps, dtype=float)
    s = s[np.isfinite(s)]
    if len(s) < 3:
        return None
    d = np.diff(s)
    dev = np.abs(d - period) * 1e6
    return SyncJitter(float(d.mean() * 1e6), float(np.percentile(dev, 50)), float(np.percentile(dev, 99)),
                      float(dev.max()), int(len(d)))


def steady_state_slice(t: np.ndarray, settle_time: float, frequency: float, period: float) -> slice:
    """Indices of the last whole reference cycles after settle_time (empty if none fit)."""
    n = len(t)
    if n == 0:
        return slice(0, 0)
    t_end = t[-1] + period
    cycles = math.floor((t_end - settle_time) * frequency + 1e-9)
    if cycles < 1:
        return slice(0, 0)
    per_cycle = round(1.0 / (frequency * period))
    start = n - cycles * per_cycle
    return slice(max(start, 0), n)


def pp_percent(error: np.ndarray, amplitude: float) -> float:
    """The paper's measure: peak-to-peak of ``error`` in % of the reference's peak-to-peak (2·amplitude)."""
    return float((error.max() - error.min()) / (2.0 * amplitude) * 100.0)


def error_stats(error: np.ndarray, window: slice, amplitude: float) -> ErrorStats | None:
    """``error``'s figures over ``window``, its non-finite samples (lost frames) left out; None if none remain."""
    e = error[window]
    e = e[np.isfinite(e)]
    if len(e) == 0:
        return None
    return ErrorStats(pp_percent=pp_percent(e, amplitude), rms=float(np.sqrt(np.mean(e * e))), samples=int(len(e)))


class Columns(Protocol):
    """Tick records read by column name: the loop's Records and a session's ticks dict alike."""

    def __getitem__(self, name: str) -> np.ndarray: ...


@dataclass(frozen=True)
class SteadyState:
    """A run's steady-state window and its tracking-error figures (None: no finite sample in the window)."""

    window: slice
    cycles: int                      # whole reference cycles in the window
    amplitude: float                 # rad, the reference's (the pp % is of 2·amplitude)
    encoder: ErrorStats | None       # e = θ_d − θ_encoder (what a lab measures)
    true: ErrorStats | None          # e = θ_d − θ_true (simulator only)

    def stats(self, error: np.ndarray) -> ErrorStats | None:
        """Another error signal of the same run (e.g. a scheme replayed offline) over this window."""
        return error_stats(error, self.window, self.amplitude)


def steady_state(ticks: Columns, settle_time: float, frequency: float, period: float,
                 amplitude: float, t: np.ndarray | None = None) -> SteadyState:
    """The one rule for every figure of merit: window → whole reference cycles → encoder/true error stats.

    ``ticks`` are a run's tick records (the loop's or a session's), read by column: "t", "error",
    "theta_d", "theta_true". ``t`` overrides the time column (a session whose fault row lacks one).
    """
    window = steady_state_slice(ticks["t"] if t is None else t, settle_time, frequency, period)
    cycles = round((window.stop - window.start) * period * frequency)
    return SteadyState(window, cycles, amplitude, error_stats(ticks["error"], window, amplitude),
                       error_stats(ticks["theta_d"] - ticks["theta_true"], window, amplitude))


def timing_stats(lateness: np.ndarray, latency: np.ndarray) -> TimingStats | None:
    late = lateness[np.isfinite(lateness)] * 1e6
    lat = latency[np.isfinite(latency)] * 1e6
    if len(late) == 0 or len(lat) == 0:
        return None
    p = np.percentile
    return TimingStats(float(p(late, 50)), float(p(late, 99)), float(late.max()),
                       float(p(lat, 50)), float(p(lat, 99)), float(lat.max()))
