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
