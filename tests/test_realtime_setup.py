"""rig.control.realtime.RealtimeSetup: what a run gets from the OS, per clock."""
import gc

from rig.control.realtime import RealtimeSetup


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
    from rig.control.realtime import _SCHED_ATTR_CALLS, _SchedAttr, _libc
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
    from rig.control.realtime import _SCHED_ATTR_CALLS, _SchedAttr, _libc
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


# -- loop.cpu: auto (the CPU with the fewest device interrupts, the writer kept off it) --

INTERRUPTS = """\
           CPU0       CPU1       CPU2
 24:          1          0          0  IO-APIC   5-edge      ACPI:Ged
 36:          0      10373          0  PCI-MSIX-0000:00:02.0   1-edge      virtio1-req.0
 39:       5054          0          7  PCI-MSIX-0000:00:03.0   2-edge      virtio2-output.0
NMI:          0          0          0   Non-maskable interrupts
LOC:      67233      77418     900000   Local timer interrupts
CAL:      37857      21794     500000   Function call interrupts
ERR:          0
"""


def test_device_interrupts_count_the_numbered_irq_lines_only() -> None:
    from rig.control.realtime import device_interrupts
    # the timer and IPI rows (LOC, CAL) come to every CPU; they are not what makes a CPU noisy
    assert device_interrupts(INTERRUPTS) == {0: 5055, 1: 10373, 2: 7}
    assert device_interrupts("") == {}
    assert device_interrupts("garbage\n 1: x y\n") == {}


def test_the_quiet_cpu_is_the_allowed_one_with_fewest_device_interrupts() -> None:
    from rig.control.realtime import device_interrupts, quiet_cpu
    counts = device_interrupts(INTERRUPTS)
    assert quiet_cpu({0, 1, 2}, counts) == 2
    assert quiet_cpu({0, 1}, counts) == 0          # CPU 2 is not ours to take (cpuset)
    assert quiet_cpu({0, 1}, {}) == 1              # a tie: the highest-numbered (CPU 0 has the housekeeping)
    assert quiet_cpu({1}, counts) is None          # one CPU: nowhere else for the writer, no pinning


def test_auto_pins_real_clock_runs_only() -> None:
    import os
    from rig.config.load import load_config
    from rig.control.realtime import loop_cpu
    base = load_config()
    sim = base.replace(loop={"clock": "sim", "cpu": "auto"}).control.loop
    assert loop_cpu(sim) is None                   # lockstep: sweep workers would all pile onto one CPU
    real = base.replace(loop={"clock": "real", "cpu": "auto"}).control.loop
    allowed = os.sched_getaffinity(0)
    assert loop_cpu(real) in (allowed if len(allowed) > 1 else {None})
    assert loop_cpu(base.replace(loop={"clock": "sim", "cpu": 0}).control.loop) == 0   # as given
    assert loop_cpu(base.control.loop) is None


def test_the_writer_process_runs_off_the_loops_cpu(tmp_path) -> None:
    import os
    import pytest
    from rig.config.load import load_config
    from rig.session.writer import SessionWriter
    allowed = os.sched_getaffinity(0)
    if len(allowed) < 2:
        pytest.skip("one CPU: nothing to keep the writer off")
    cpu = min(allowed)
    cfg = load_config().replace(loop={"clock": "real", "duration": 0.01, "cpu": cpu})
    writer = SessionWriter(tmp_path / "s.mcap", cfg, iface=None)
    try:
        assert writer.loop_cpu == cpu
        # set before the writer said it was ready, so before any of its threads started
        assert os.sched_getaffinity(writer._proc.pid) == allowed - {cpu}
    finally:
        writer.close()
    unpinned = SessionWriter(tmp_path / "u.mcap", cfg.replace(loop={"cpu": None}), iface=None)
    try:
        assert unpinned.loop_cpu is None and os.sched_getaffinity(unpinned._proc.pid) == allowed
    finally:
        unpinned.close()
