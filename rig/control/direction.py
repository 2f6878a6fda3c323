"""The bring-up direction check: does a positive voltage make θ grow, before any feedback runs?

Motor wiring and encoder mounting are arbitrary on a bench, so about half the benches rig meets
would close the loop with positive feedback (it then stops on the angle limit at the voltage
clamp). ODrive measures the encoder's direction against the motor's before closed-loop control;
this does the same, through the profile's own read/write (the real frames), after ``activate``
and before the loop's first tick:

1. the pendulum must be still: the count stays within ``still_counts`` for ``still_time``;
2. an open-loop doublet: +amplitude for ``pulse``, then −amplitude for ``pulse`` (it ends near
   rest), the encoder watched; the sign of the first excursion of ``excursion_counts`` from the
   count at the pulse's start, within ``window`` of it, decides;
3. the expected sign (θ grows): wait until still again, then the loop runs. The opposite sign:
   stop, exit 1, "polarity reversed: …; set encoder.direction: …". No excursion: stop, exit 1,
   and the drive's own report of the voltage it applied says which it is — the drive did not
   apply it, or the encoder is not on this shaft.

The devices report (samples, drive status, EMCY), the checks decide: drive statuses go to a
:class:`SafetyChecks` of the check's own (drive enabled, reporting, fault), reported faults stop
it, and any motion beyond ``max_motion`` (or the angle limit) stops it. A stop raises
:class:`StopRun`, so the loop's one stop path shuts the drive down. In lockstep the check runs on
the simulated physics through the same frames, tick by tick, so runs stay bit-identical.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from rig.drivers.system import DriveStatus, SystemInterface

from rig.config.load import RigConfig
from rig.control.pacing import LockstepPacer, RealTimePacer
from rig.control.safety import EXIT_FAULT, SafetyChecks, StopRun

EXPECTED, REVERSED, NO_MOTION_DRIVE, NO_MOTION_ENCODER = ("expected", "reversed", "no motion: drive not applying",
                                                          "no motion: encoder not on this shaft")
EVENT = "direction_check"


@dataclass
class DirectionResult:
    """What the check found (the session records :meth:`describe`)."""

    outcome: str = "not run"
    counts: int = 0              # the first excursion, in θ's counts (direction × the encoder's)
    encoder_counts: int = 0      # ... as the encoder counted it
    after_s: float = math.nan    # s from the pulse's start to the first excursion
    applied: float = math.nan    # the largest voltage the drive reported applied during the +V half
    ticks: int = 0               # SYNC periods the check took, in all
    reason: str = ""
    settings: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        return {"outcome": self.outcome, "counts": self.counts, "encoder_counts": self.encoder_counts,
                "after_s": None if math.isnan(self.after_s) else round(self.after_s, 6),
                "applied_v": None if math.isnan(self.applied) else round(self.applied, 6),
                "ticks": self.ticks, "reason": self.reason, **self.settings}


class _CheckObserver:
    """The system's observer while the check runs: statuses to the check's safety, truth ignored
    (the loop's columns are not the check's), events to the run's log."""

    def __init__(self, on_status: Callable[[DriveStatus], None], on_event: Callable[..., None]) -> None:
        self.on_drive_status = on_status
        self.on_event = on_event

    def on_truth(self, tick: int, angle: float) -> None:
        pass


class DirectionCheck:
    """One run of the check on a configured, activated ``system``. :meth:`run` returns the result
    when the direction is the expected one and the pendulum is still again; else raises StopRun."""

    def __init__(self, cfg: RigConfig, system: SystemInterface, counters: Any,
                 event: Callable[..., None]) -> None:
        self.cfg, self.system, self.event = cfg, system, event
        c = cfg.control
        self.dc = dc = c.direction_check
        self.period = T = c.loop.period
        self.direction = cfg.encoder.direction
        self.rad_per_count = cfg.rad_per_count
        self.pulse_ticks = max(1, round(dc.pulse / T))
        self.window_ticks = max(self.pulse_ticks, round(dc.window / T))
        self.still_ticks = max(1, round(dc.still_time / T))
        self.settle_ticks = max(self.still_ticks + 1, round(dc.settle_timeout / T))
        n = 2 * self.settle_ticks + max(2 * self.pulse_ticks, self.window_ticks + 1) + 2
        self.commands = np.zeros(n)
        self.applied = np.full(n, np.nan)
        self.safety = SafetyChecks(cfg, counters, self.commands, system.command_unit, applied=self.applied)
        # applied against commanded is the check's own verdict here (no motion: what the drive
        # reported it applied), so the loop's mismatch stop does not pre-empt it
        self.safety.mismatch_limit = math.inf
        lockstep = c.loop.clock == "sim"
        self.pacer = LockstepPacer(T) if lockstep or c.loop.sync_source == "kernel" else \
            RealTimePacer(T, c.loop.spin_us)
        self.max_missed = c.loop.max_missed_in_row
        self.angle_limit = c.safety.angle_limit
        self.j = 0
        self.missed = 0
        self.origin = math.nan           # θ where the check began (max_motion is from here)
        self.result = DirectionResult(settings={
            "amplitude_v": dc.amplitude, "pulse_s": dc.pulse, "window_s": dc.window,
            "excursion_counts": dc.excursion_counts, "max_motion_rad": dc.max_motion,
            "encoder_direction": self.direction})

    # -- one tick: poll, pace, read, judge, write --
    def _tick(self, volts: float) -> int | None:
        """SYNC j with ``volts`` commanded after it; θ's count (None: no valid sample)."""
        system, safety, j = self.system, self.safety, self.j
        if j >= len(self.commands):
            self._stop("the check ran out of its ticks (a bug)")
        system.poll()
        try:
            system.check_abort()         # a stop request (a signal) or a reported fault: the loop's own stop
        except StopRun as stop:
            self._stop(stop.reason, prefix=False, exit_code=stop.exit_code)
        if system.fault is not None:
            self._stop(system.fault.reason, prefix=False)
        safety.drive_silent(j)
        if safety.pending is not None:
            self._stop(safety.pending.reason, prefix=False)
        self.pacer.wait(j)
        s = system.read(j)
        count = None
        if s.valid:
            self.missed = 0
            angle = s.angle
            if self.origin != self.origin:
                self.origin = angle
            if abs(angle - self.origin) > self.dc.max_motion or abs(angle) > self.angle_limit:
                self._write(0.0)
                self._stop(f"the pendulum moved {angle - self.origin:+.4f} rad, more than "
                           f"direction_check.max_motion {self.dc.max_motion:g} rad (or safety.angle_limit)")
            count = round(angle / self.rad_per_count)
        else:
            self.missed += 1
            if self.missed >= self.max_missed:
                self._write(0.0)
                self._stop(f"encoder {'reports its position not valid' if s.received else 'silent'} for "
                           f"{self.missed} ticks in a row (max_missed_in_row={self.max_missed})")
        self._write(volts)
        return count

    def _write(self, volts: float) -> None:
        self.commands[self.j] = volts
        self.system.write(volts)
        self.j += 1

    def _stop(self, why: str, prefix: bool = True, exit_code: int = EXIT_FAULT) -> None:
        r = self.result
        r.ticks = self.j
        if r.outcome == "not run":
            r.outcome = "stopped"
        r.reason = f"direction check: {why}" if prefix else why
        self.event(EVENT, **r.describe())
        raise StopRun(r.reason, exit_code)

    def _still(self, when: str) -> int:
        """0 V until the count has stayed within still_counts for still_time; the last count."""
        start, lo, hi, last = self.j, None, None, None
        began = self.j
        while True:
            if self.j - began > self.settle_ticks:
                self._stop(f"the pendulum is not still {when} within direction_check.settle_timeout "
                           f"{self.dc.settle_timeout:g} s (its count wanders more than still_counts "
                           f"{self.dc.still_counts} over still_time {self.dc.still_time:g} s)")
            c = self._tick(0.0)
            if c is None:
                continue                 # a lost sample says nothing of stillness (too many: _tick stops)
            last = c
            if lo is None or max(hi, c) - min(lo, c) > self.dc.still_counts:
                start, lo, hi = self.j - 1, c, c
            else:
                lo, hi = min(lo, c), max(hi, c)
            if self.j - start >= self.still_ticks:
                return last

    # -- the check --
    def run(self) -> DirectionResult:
        system, r, dc = self.system, self.result, self.dc
        saved = system.observer
        system.observer = _CheckObserver(self.safety.drive, self.event)
        try:
            self.pacer.start()
            c0 = self._still("before the pulse")
            p, w = self.pulse_ticks, self.window_ticks
            j0 = self.j
            first: tuple[int, int] | None = None
            largest = 0
            for i in range(max(2 * p, w + 1)):
                volts = dc.amplitude if i < p else -dc.amplitude if i < 2 * p else 0.0
                c = self._tick(volts)
                if c is None or i > w:
                    continue
                moved = c - c0
                largest = moved if abs(moved) > abs(largest) else largest
                if first is None and abs(moved) >= dc.excursion_counts:
                    first = (i, moved)
            # the statuses sent at SYNC j0+1 .. j0+p report the +V half's commands
            system.poll()
            applied = self.applied[j0 + 1:j0 + p + 1]
            applied = applied[~np.isnan(applied)]
            r.applied = float(applied.max()) if applied.size else math.nan
            if first is None:
                self._no_motion(largest)
            i, moved = first
            r.counts, r.encoder_counts, r.after_s = moved, moved * self.direction, i * self.period
            if moved < 0:
                r.outcome = REVERSED
                fix = -self.direction
                self._stop(f"polarity reversed: the encoder counted {r.encoder_counts:+d} for a "
                           f"+{dc.amplitude:g} V pulse" + (f" (encoder.direction is {self.direction})"
                                                           if self.direction != 1 else "")
                           + f"; set encoder.direction: {fix}", prefix=False)
            r.outcome = EXPECTED
            self._still("after the pulse")
            system.finish()             # the last check tick's status and truth, to the check's observer
            r.ticks = self.j
            r.reason = (f"direction check: the encoder counted {r.encoder_counts:+d} {r.after_s * 1e3:.0f} ms into a "
                        f"+{dc.amplitude:g} V pulse: θ grows with the voltage (encoder.direction {self.direction})")
            self.event(EVENT, **r.describe())
            return r
        finally:
            system.observer = saved
            system.rebase()

    def _no_motion(self, largest: int) -> None:
        r, dc = self.result, self.dc
        seen = f"the encoder counted {largest * self.direction:+d} (fewer than {dc.excursion_counts}) within " \
               f"{dc.window:g} s of a +{dc.amplitude:g} V pulse"
        unit = self.system.command_unit
        if math.isnan(r.applied):
            r.outcome = NO_MOTION_DRIVE
            self._stop(f"no motion: {seen}, and the drive reported no applied voltage: is it powered and "
                       f"driving?")
        if r.applied < 0.5 * dc.amplitude:
            r.outcome = NO_MOTION_DRIVE
            self._stop(f"no motion: {seen}; the drive reports {r.applied:+.3f} {unit} applied: the drive is "
                       f"not applying the voltage (its power stage, the motor's wiring, its voltage mode)")
        r.outcome = NO_MOTION_ENCODER
        self._stop(f"no motion: {seen}, though the drive reports {r.applied:+.3f} {unit} applied: the encoder "
                   f"is not on this shaft (its coupling, or another axis' encoder at this node), or the pulse "
                   f"cannot turn it (friction: raise direction_check.amplitude)")
