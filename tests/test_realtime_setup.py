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
