"""Keeping the loop on an absolute 1 kHz schedule (real clock) or on simulated time (lockstep).

Real time: a coarse ``time.sleep`` up to ``spin_us`` before the deadline, then a busy spin
on ``perf_counter_ns``. The spin does not call ``sleep(0)``: with Linux's timer slack that
alone can oversleep by 50 µs. Deadlines are absolute (t0 + k·T), so lateness never
accumulates.
"""
from __future__ import annotations

import time


class RealTimePacer:
    def __init__(self, period: float, spin_us: float) -> None:
        self.period_ns = round(period * 1e9)
        self.spin_ns = round(spin_us * 1e3)
        self.t0_ns = 0

    def start(self) -> None:
        self.t0_ns = time.perf_counter_ns() + self.period_ns

    def now(self) -> float:
        """Seconds since the schedule's origin."""
        return (time.perf_counter_ns() - self.t0_ns) * 1e-9

    def wait(self, k: int) -> float:
        """Block until tick k's deadline; return its lateness in seconds (≥ 0)."""
        deadline = self.t0_ns + k * self.period_ns
        clock, sleep = time.perf_counter_ns, time.sleep
        remaining = deadline - clock()
        if remaining > self.spin_ns:
            sleep((remaining - self.spin_ns) * 1e-9)
        now = clock()
        while now < deadline:
            now = clock()
        return (now - deadline) * 1e-9


class LockstepPacer:
    """Simulated time: tick k happens at exactly k·T, with no waiting at all."""

    def __init__(self, period: float) -> None:
        self.period = period
        self.k = 0

    def start(self) -> None:
        self.k = 0

    def now(self) -> float:
        return self.k * self.period

    def wait(self, k: int) -> float:
        self.k = k
        return 0.0
