"""rig.realtime.RealtimeSetup: what a run gets from the OS, per clock."""
import gc

from rig.realtime import RealtimeSetup


def test_lockstep_takes_no_real_time_aids_and_leaves_the_collector_as_it_was() -> None:
    # a lockstep run never sleeps and has no deadlines; its loop turns the collector off itself.
    # The full collection of the real-clock set-up cost ~30 ms per run (every experiment, replay)
    assert gc.isenabled()
    frozen = gc.get_freeze_count()
    with RealtimeSetup(priority=50, lockstep=True) as rt:
        assert gc.isenabled() and gc.get_freeze_count() == frozen
    assert str(rt.report) == "none"
    assert gc.isenabled() and gc.get_freeze_count() == frozen


def test_real_clock_freezes_the_collector_for_the_run_and_restores_it() -> None:
    assert gc.isenabled()
    with RealtimeSetup() as rt:
        assert not gc.isenabled() and gc.get_freeze_count() > 0
    assert "gc frozen+disabled" in rt.report.granted
    assert gc.isenabled() and gc.get_freeze_count() == 0


def _slice_ns() -> int | None:
    import ctypes
    import platform
    from rig.realtime import _SCHED_ATTR_CALLS, _SchedAttr, _libc
    calls = _SCHED_ATTR_CALLS.get(platform.machine())
    if calls is None:
        return None
    a = _SchedAttr()
    assert _libc().syscall(calls[1], 0, ctypes.byref(a), ctypes.sizeof(_SchedAttr), 0) == 0
    return a.runtime


def test_a_short_time_slice_is_asked_for_reported_and_given_back() -> None:
    before = _slice_ns()
    with RealtimeSetup(slice_us=100.0) as rt:
        during = _slice_ns()
    text = str(rt.report)
    # granted exactly where the kernel keeps the value (Linux >= 6.12), else reported as refused
    if during == 100_000:
        assert "time slice 100 µs" in text
    else:
        assert "time slice" in text and "refused" in text
    assert _slice_ns() == before


def test_no_slice_asked_for_by_default_nor_in_lockstep() -> None:
    before = _slice_ns()
    with RealtimeSetup(lockstep=True, slice_us=100.0) as rt:
        assert _slice_ns() == before
    assert "slice" not in str(rt.report)
    with RealtimeSetup() as rt:
        assert _slice_ns() == before
    assert "slice" not in str(rt.report)


def _set_slice_ns(ns: int) -> bool:
    import ctypes
    import platform
    from rig.realtime import _SCHED_ATTR_CALLS, _SchedAttr, _libc
    calls = _SCHED_ATTR_CALLS.get(platform.machine())
    if calls is None:
        return False
    a = _SchedAttr(size=ctypes.sizeof(_SchedAttr), policy=0, nice=0, runtime=ns)
    return _libc().syscall(calls[0], 0, ctypes.byref(a), 0) == 0


def test_a_slice_the_user_had_set_is_the_one_given_back() -> None:
    # the restore asks for the kernel's default first; a custom slice that was there before must
    # come back (a kernel without custom slices keeps its own value, and then there is nothing to see)
    import pytest
    if not _set_slice_ns(500_000) or _slice_ns() != 500_000:
        pytest.skip("this kernel has no custom EEVDF slices (Linux < 6.12)")
    try:
        with RealtimeSetup(slice_us=100.0):
            assert _slice_ns() == 100_000
        assert _slice_ns() == 500_000
    finally:
        _set_slice_ns(0)                    # the kernel's default again, for the other tests


def test_a_refused_fifo_request_still_gets_the_short_slice(monkeypatch) -> None:
    # without CAP_SYS_NICE SCHED_FIFO is refused; the loop then runs under normal scheduling
    # and should still get the short slice (before, a FIFO request meant no slice either way)
    import errno
    import os

    def refuse(*_args):
        raise OSError(errno.EPERM, os.strerror(errno.EPERM))
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    before = _slice_ns()
    with RealtimeSetup(priority=50, slice_us=100.0) as rt:
        during = _slice_ns()
    text = str(rt.report)
    assert "SCHED_FIFO" in text and "refused" in text
    if during == 100_000:
        assert "time slice 100 µs" in text
    else:
        assert "time slice" in text      # asked for, and reported refused by this kernel
    assert _slice_ns() == before
