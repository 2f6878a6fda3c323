"""Operating-system help for a steady 1 kHz loop, each part taken only if the OS grants it.

* garbage collector frozen and disabled for the run (a full collection costs milliseconds);
* timer slack of 1 ns (Linux's default 50 µs slack makes every short sleep oversleep);
* optional SCHED_FIFO priority and CPU affinity, which need privileges (CAP_SYS_NICE).
What was granted is reported, so a benchmark says under which conditions it ran.
A lockstep run has no deadlines and never sleeps: it takes only the CPU affinity asked for (the
loop keeps the collector off by itself); the full collection alone cost ~30 ms per run.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from dataclasses import dataclass, field

PR_SET_TIMERSLACK, PR_GET_TIMERSLACK = 29, 30


@dataclass
class RealtimeReport:
    granted: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        text = ", ".join(self.granted) or "none"
        if self.refused:
            text += f" (refused: {', '.join(self.refused)})"
        return text


def _libc() -> ctypes.CDLL:
    """glibc by its soname first: find_library runs ``ldconfig -p`` in a subprocess (~7 ms)."""
    try:
        return ctypes.CDLL("libc.so.6", use_errno=True)
    except OSError:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


class RealtimeSetup:
    """Context manager around a run; restores everything it changed."""

    def __init__(self, priority: int = 0, cpu: int | None = None, lockstep: bool = False) -> None:
        self.priority, self.cpu, self.lockstep = priority, cpu, lockstep
        self.report = RealtimeReport()
        self._gc_was_enabled = gc.isenabled()
        self._frozen = False
        self._slack: int | None = None
        self._libc = None
        self._sched: tuple[int, os.sched_param] | None = None
        self._affinity: set[int] | None = None

    def __enter__(self) -> "RealtimeSetup":
        if not self.lockstep:
            self._real_time_aids()
        if self.cpu is not None and hasattr(os, "sched_setaffinity"):
            try:
                self._affinity = os.sched_getaffinity(0)
                os.sched_setaffinity(0, {self.cpu})
                self.report.granted.append(f"affinity cpu {self.cpu}")
            except OSError as exc:
                self._affinity = None
                self.report.refused.append(f"affinity ({exc.strerror})")
        if self.priority > 0 and not self.lockstep and hasattr(os, "sched_setscheduler"):
            try:
                self._sched = (os.sched_getscheduler(0), os.sched_getparam(0))
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
                self.report.granted.append(f"SCHED_FIFO {self.priority}")
            except OSError as exc:
                self._sched = None
                self.report.refused.append(f"SCHED_FIFO ({exc.strerror})")
        return self

    def _real_time_aids(self) -> None:
        """The collector frozen and off, timer slack 1 ns: for the real clock's deadlines."""
        gc.collect()
        gc.freeze()
        gc.disable()
        self._frozen = True
        self.report.granted.append("gc frozen+disabled")
        try:
            libc = _libc()
            slack = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
            if slack >= 0 and libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0:
                self._libc, self._slack = libc, slack
                self.report.granted.append(f"timer slack 1 ns (was {slack} ns)")
            else:
                self.report.refused.append("timer slack")
        except (OSError, AttributeError):
            self.report.refused.append("timer slack")

    def __exit__(self, *exc: object) -> None:
        if self._sched is not None:
            try:
                os.sched_setscheduler(0, *self._sched)
            except OSError:
                pass
        if self._affinity is not None:
            try:
                os.sched_setaffinity(0, self._affinity)
            except OSError:
                pass
        if self._libc is not None and self._slack is not None:
            self._libc.prctl(PR_SET_TIMERSLACK, self._slack, 0, 0, 0)
        if self._frozen:
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()
