"""The run's safety checks: what ends a run, judged from what the loop and the drive report.

The hardware component reports facts (samples, drive status, EMCY, bus trouble); the
checks here decide. Each check that trips leaves a :class:`StopRun` in ``pending`` (or
raises it, on the loop's own path), and the loop stops at the next tick boundary with the
drive disabled. docs/faults.md lists every check with the test that proves it.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from rig.drivers.system import DriveStatus, Sample

EXIT_OK, EXIT_FAULT, EXIT_INTERRUPTED = 0, 1, 130


class StopRun(Exception):
    """Raised inside the loop to end a run safely with a reason."""

    def __init__(self, reason: str, exit_code: int = EXIT_FAULT) -> None:
        super().__init__(reason)
        self.reason, self.exit_code = reason, exit_code


class SafetyChecks:
    """Encoder loss, angle limit, drive state and applied-vs-commanded, overrun budget."""

    def __init__(self, cfg, counters, commands: np.ndarray, unit: str = "V",
                 lateness: np.ndarray | None = None, latency: np.ndarray | None = None,
                 applied: Any = None) -> None:
        c = cfg.control
        self.counters = counters
        self.period = c.loop.period
        self.max_missed = c.loop.max_missed_in_row
        self.lockstep = c.loop.clock == "sim"
        self.answer_timeout = c.loop.encoder_timeout
        self.angle_limit = c.safety.angle_limit
        self.budget = c.loop.overrun_budget
        s = c.safety
        self.tolerance = s.applied_tolerance
        self.mismatch_limit = s.applied_mismatch_ticks
        self.silent_limit = s.drive_silent_ticks
        self.commands = commands          # the recorder's v_a column: the command of each tick
        try:                              # ... read through a memoryview: the same float, 2x cheaper per status
            self._command_view = memoryview(commands)
        except TypeError:
            self._command_view = commands
        self.lateness, self.latency = lateness, latency   # ... and when it went out (real clock)
        # where each status's applied value is recorded (the recorder's v_applied column, a memoryview):
        # the loop routes drive statuses here directly, one call per status instead of two
        self.applied = applied
        self.unit = unit
        self.pending: StopRun | None = None
        self._stale_at_streak = 0         # stale answers counted when the current miss streak began
        self._mismatch = 0                # consecutive statuses whose applied value disagrees
        self._last_status = -1            # tick of the last drive status
        self.status_deadline = self.silent_limit   # the loop asks drive_silent() past this tick only
        self._seen_enabled = False

    def stop(self, reason: str, exit_code: int = EXIT_FAULT) -> None:
        """Stop at the next tick boundary (safe from a signal handler: it only sets a field)."""
        if self.pending is None:
            self.pending = StopRun(reason, exit_code)

    # -- the encoder sample --
    def sample(self, k: int, s: Sample) -> bool:
        """Count tick k's sample; True if usable. Raises StopRun after max_missed_in_row."""
        c = self.counters
        if s.valid:
            c.missed_in_row = 0
            return True
        if c.missed_in_row == 0:
            self._stale_at_streak = c.stale_samples - s.late
        c.missed_samples += 1
        c.missed_in_row += 1
        if c.missed_in_row >= self.max_missed:
            n, late = c.missed_in_row, c.stale_samples - self._stale_at_streak
            if late:
                within = "" if self.lockstep else f" within encoder_timeout {self.answer_timeout * 1e3:g} ms"
                raise StopRun(f"encoder answers late: {n} ticks in a row had no answer to their own SYNC{within}; "
                              f"{late} answer(s) to earlier SYNCs arrived (max_missed_in_row={self.max_missed})")
            if s.received:
                raise StopRun(f"encoder reports its position not valid for {n} ticks in a row "
                              f"(max_missed_in_row={self.max_missed})")
            raise StopRun(f"encoder silent for {n} ticks in a row (max_missed_in_row={self.max_missed})")
        return False

    def angle(self, raw: float) -> None:
        if abs(raw) > self.angle_limit:
            raise StopRun(f"angle limit: |θ| = {abs(raw):.4f} rad > angle_limit {self.angle_limit} rad")

    # -- the drive's reports --
    def drive(self, d: DriveStatus) -> None:
        """A drive status arrived: it must say enabled, and its applied value must follow the command.
        (Its applied value is recorded first, at its tick, when ``applied`` is given.)"""
        tick = d.tick
        if tick >= 0 and self.applied is not None:
            self.applied[tick] = d.applied
        self._last_status = tick
        self.status_deadline = tick + self.silent_limit
        if d.fault:
            return                          # the profile raises the fault itself, with the EMCY
        if not d.enabled:
            when = "at start" if not self._seen_enabled else f"at tick {tick}"
            verb = "is not in" if not self._seen_enabled else "left"
            self.stop(f"drive {verb} operation enabled {when}: it reports '{d.state}' "
                      f"(statusword 0x{d.word:04X})")
            return
        self._seen_enabled = True
        if d.limiting or tick < 0:
            self._mismatch = 0
            return
        # the status sent at SYNC k reports what was applied during tick k-1 (0 before the first tick)
        j = tick - 1
        if j >= 0 and not self.lockstep and self.lateness is not None and \
                self.lateness[j] + self.latency[j] > self.period:
            return      # tick j's command went out after SYNC j+1: which command applied is unknown
        cmd = self._command_view[j] if j >= 0 else 0.0
        diff = d.applied - cmd
        if diff > self.tolerance or diff < -self.tolerance:
            self._mismatch += 1
            if self._mismatch > self.mismatch_limit:
                self.stop(f"drive does not apply the command: it reports {d.applied:+.3f} {self.unit} against "
                          f"{cmd:+.3f} {self.unit} commanded, {self._mismatch} ticks in a row off by more than "
                          f"safety.applied_tolerance {self.tolerance:g} {self.unit}")
        else:
            self._mismatch = 0

    def drive_silent(self, k: int) -> None:
        """Tick k starts: the drive must have reported within drive_silent_ticks."""
        if k > self.status_deadline:
            self.stop(f"drive silent: no status for {k - max(self._last_status, 0)} ticks "
                      f"(safety.drive_silent_ticks={self.silent_limit})")

    # -- deadlines --
    def overrun(self, k: int, over: float) -> None:
        """Tick k's command went out ``over`` s after tick k+1 was due: count, apply the budget."""
        c = self.counters
        c.missed_deadlines += 1
        if over > c.max_overrun:
            c.max_overrun = over
        if self.budget is not None and c.missed_deadlines > self.budget:
            raise StopRun(f"overrun budget exceeded: {c.missed_deadlines} ticks missed the "
                          f"{self.period * 1e3:g} ms deadline (overrun_budget {self.budget}), "
                          f"largest {c.max_overrun * 1e6:.0f} µs late")
