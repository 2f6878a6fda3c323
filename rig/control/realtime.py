"""Operating-system help for a steady 1 kHz loop, each part taken only if the OS grants it.

* garbage collector frozen and disabled for the run (a full collection costs milliseconds);
* timer slack of 1 ns (Linux's default 50 µs slack makes every short sleep oversleep);
* a short EEVDF time slice for the loop thread (Linux >= 6.12, no privileges needed): the kernel
  then lets the waking loop preempt a neighbour at once instead of at the end of the
  neighbour's slice (~1.4 ms here); measured with a Foxglove-like client busy on the same cores;
* optional SCHED_FIFO priority, which needs privileges (CAP_SYS_NICE);
* CPU affinity: a CPU named in the config, or with ``cpu: auto`` (real clock only) the CPU that
  takes the fewest device interrupts, the session writer and its live server kept off it
  (:func:`loop_cpu`, :func:`quiet_cpu`).
What was granted is reported, so a benchmark says under which conditions it ran.
A lockstep run has no deadlines and never sleeps: it takes only the CPU affinity asked for (the
loop keeps the collector off by itself); the full collection alone cost ~30 ms per run.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import platform
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rig.config.schema import LoopConfig

PR_SET_TIMERSLACK, PR_GET_TIMERSLACK = 29, 30
# sched_setattr / sched_getattr (no wrapper in glibc or in Python's os module)
_SCHED_ATTR_CALLS = {"x86_64": (314, 315), "aarch64": (274, 275)}


class _SchedAttr(ctypes.Structure):
    """struct sched_attr (linux/sched/types.h), SCHED_ATTR_SIZE_VER1. For a SCHED_OTHER thread,
    ``runtime`` is its custom time slice in ns (Linux >= 6.12; older kernels ignore it)."""
    _fields_ = [("size", ctypes.c_uint32), ("policy", ctypes.c_uint32), ("flags", ctypes.c_uint64),
                ("nice", ctypes.c_int32), ("priority", ctypes.c_uint32), ("runtime", ctypes.c_uint64),
                ("deadline", ctypes.c_uint64), ("period", ctypes.c_uint64), ("util_min", ctypes.c_uint32),
                ("util_max", ctypes.c_uint32)]


@dataclass
class RealtimeReport:
    granted: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        text = ", ".join(self.granted) or "none"
        if self.refused:
            text += f" (refused: {', '.join(self.refused)})"
        return text


def device_interrupts(text: str) -> dict[int, int]:
    """Interrupts per CPU column of /proc/interrupts from devices: the numbered IRQ lines (a
    disk's or a network card's completions), not the named per-CPU ones (timer, IPIs), which
    every CPU takes."""
    lines = text.splitlines()
    if not lines:
        return {}
    cpus = [int(c[3:]) for c in lines[0].split() if c.startswith("CPU") and c[3:].isdigit()]
    counts = dict.fromkeys(cpus, 0)
    for line in lines[1:]:
        irq, _, rest = line.partition(":")
        if not irq.strip().isdigit():
            continue
        for cpu, cell in zip(cpus, rest.split()):
            if not cell.isdigit():
                break
            counts[cpu] += int(cell)
    return counts


def quiet_cpu(allowed: set[int], counts: dict[int, int]) -> int | None:
    """The CPU of ``allowed`` with the fewest device interrupts (the highest-numbered of a tie:
    CPU 0 takes most housekeeping), or None with fewer than two CPUs: pinning the loop is only
    worth it where the rest of the process and the writer have somewhere else to go."""
    if len(allowed) < 2:
        return None
    return min(sorted(allowed), key=lambda c: (counts.get(c, 0), -c))


def loop_cpu(loop: "LoopConfig") -> int | None:
    """The CPU the loop is pinned to: ``loop.cpu`` as given; ``auto``: the quietest CPU, in
    real time only (lockstep has no deadlines, and the workers of a sweep would all pile onto
    the same CPU)."""
    if loop.cpu != "auto":
        return loop.cpu
    if loop.clock != "real" or not hasattr(os, "sched_getaffinity"):
        return None
    try:
        with open("/proc/interrupts", encoding="ascii", errors="replace") as f:
            counts = device_interrupts(f.read())
    except OSError:
        counts = {}
    return quiet_cpu(os.sched_getaffinity(0), counts)


def _libc() -> ctypes.CDLL:
    """glibc by its soname first: find_library runs ``ldconfig -p`` in a subprocess (~7 ms)."""
    try:
        return ctypes.CDLL("libc.so.6", use_errno=True)
    except OSError:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


class RealtimeSetup:
    """Context manager around a run; restores everything it changed."""

    def __init__(self, priority: int = 0, cpu: int | None = None, lockstep: bool = False,
                 slice_us: float = 0.0) -> None:
        self.priority, self.cpu, self.lockstep, self.slice_us = priority, cpu, lockstep, slice_us
        self._slice: tuple[ctypes.CDLL, int, _SchedAttr] | None = None   # libc, setattr call, the attrs before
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
        # SCHED_FIFO has no slices; a FIFO request that was refused still gets the short slice
        if self.slice_us > 0 and not self.lockstep and self._sched is None:
            self._short_slice()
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

    def _short_slice(self) -> None:
        """Ask for a ``slice_us`` EEVDF slice for this thread; read it back: a kernel before 6.12
        accepts the call and ignores the value, which is then reported as refused."""
        calls = _SCHED_ATTR_CALLS.get(platform.machine())
        if calls is None:
            self.report.refused.append(f"time slice (no sched_setattr number for {platform.machine()})")
            return
        try:
            libc = _libc()
            size = ctypes.sizeof(_SchedAttr)
            before = _SchedAttr()
            if libc.syscall(calls[1], 0, ctypes.byref(before), size, 0) != 0 or before.policy != 0:
                self.report.refused.append("time slice (sched_getattr failed or not SCHED_OTHER)")
                return
            want = round(self.slice_us * 1e3)
            attr = _SchedAttr(size=size, policy=0, nice=before.nice, runtime=want)
            if libc.syscall(calls[0], 0, ctypes.byref(attr), 0) != 0:
                self.report.refused.append(f"time slice ({os.strerror(ctypes.get_errno())})")
                return
            self._slice = (libc, calls[0], before)
            now = _SchedAttr()
            if libc.syscall(calls[1], 0, ctypes.byref(now), size, 0) != 0 or now.runtime != want:
                self.report.refused.append("time slice (this kernel has no custom EEVDF slices)")
                return
            self.report.granted.append(f"time slice {self.slice_us:g} µs (was {before.runtime / 1e3:g} µs)")
        except (OSError, AttributeError):
            self.report.refused.append("time slice")

    @staticmethod
    def _restore_slice(libc: ctypes.CDLL, call: int, before: _SchedAttr) -> None:
        """Back to the slice the thread had. sched_getattr reports the slice in use either way, so
        writing that value back would make the kernel's default a custom slice (one that no longer
        follows the kernel's setting): the default is asked for first (runtime 0), and the value
        read before is set only if the default is not it (a slice the user had set)."""
        size = ctypes.sizeof(before)
        default = _SchedAttr(size=size, policy=0, nice=before.nice, runtime=0)
        now = _SchedAttr()
        get = _SCHED_ATTR_CALLS[platform.machine()][1]
        if libc.syscall(call, 0, ctypes.byref(default), 0) != 0 or \
                libc.syscall(get, 0, ctypes.byref(now), size, 0) != 0 or now.runtime != before.runtime:
            libc.syscall(call, 0, ctypes.byref(before), 0)

    def __exit__(self, *exc: object) -> None:
        if self._slice is not None:
            self._restore_slice(*self._slice)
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
