"""drivers/system.py's KernelSync, shared by both profiles (loop.sync_source: kernel): the SYNC
sequence it hands the bus, and its pacing on received SYNCs (pending SYNC, frames before a SYNC
to the profile's leftover handler, the lost-SYNC stop). Deterministic: the SYNCs are put on a
python-can virtual bus by the test, not sent by a timer. The real BCM run is the VM tests'
(tests/socketcan/test_two_process.py and test_cia402.py, test_kernel_sync_paces_the_loop_...)."""
from __future__ import annotations

import can
import pytest

from rig.drivers.system import HardwareFault, KernelSync, Sample, SystemTiming

T = 0.001


@pytest.fixture
def buses():
    rig = can.Bus(interface="virtual", channel="ks", receive_own_messages=False)
    other = can.Bus(interface="virtual", channel="ks")
    yield rig, other
    rig.shutdown()
    other.shutdown()


def _timing(n: int = 8) -> SystemTiming:
    return SystemTiming(period=T, lockstep=False, answer_timeout=0.8 * T, startup_timeout=0.05,
                        kernel_sync=True, n_ticks=n)


def _sync(c: int) -> can.Message:
    return can.Message(arbitration_id=0x080, is_extended_id=False, data=[c])


def test_the_sequence_handed_to_the_bus_is_the_counter_1_to_overflow(buses) -> None:
    rig, _ = buses
    ks = KernelSync(rig, 0x080, 240, _timing())
    ks.start()
    try:
        frames = ks.task.messages
        assert [m.data[0] for m in frames] == list(range(1, 241))
        assert {m.arbitration_id for m in frames} == {0x080} and ks.task.period == T
    finally:
        assert ks.stop() is None and ks.task is None


def test_pacing_on_received_syncs_keeps_order_and_hands_other_frames_on(buses) -> None:
    rig, other = buses
    ks = KernelSync(rig, 0x080, 240, _timing())
    seen: list[int] = []
    for m in (can.Message(arbitration_id=0x190, data=[1, 2]), _sync(7),
              can.Message(arbitration_id=0x1A0, data=[3]), _sync(8), _sync(9)):
        other.send(m)
    ks.poll(lambda m: seen.append(m.arbitration_id))
    assert seen == [0x190] and ks.pending is not None and ks.pending.data[0] == 7   # stops at the SYNC
    ks.poll(lambda m: seen.append(m.arbitration_id))
    assert seen == [0x190]                                 # a pending SYNC is not passed over
    s = Sample()
    assert ks.wait(0, s, lambda m: seen.append(m.arbitration_id)) == 7 and s.sync_lateness == 0.0
    t0 = s.sync_time
    assert ks.wait(1, s, lambda m: seen.append(m.arbitration_id)) == 8
    assert seen == [0x190, 0x1A0]                          # the frame before SYNC 8 went to leftover
    assert s.sync_lateness == pytest.approx(s.sync_time - (t0 + T))
    assert ks.wait(2, s, seen.append) == 9
    assert list(ks.stamps[:3]) == sorted(ks.stamps[:3]) and ks.stamps[0] == t0


def test_a_sync_with_the_wrong_shape_is_not_a_tick(buses) -> None:
    rig, other = buses
    ks = KernelSync(rig, 0x080, 240, _timing())
    other.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=[1, 2]))
    other.send(can.Message(arbitration_id=0x080, is_extended_id=True, data=[1]))
    other.send(_sync(3))
    odd: list[can.Message] = []
    assert ks.wait(0, Sample(), odd.append) == 3 and len(odd) == 2


def test_no_sync_is_a_one_line_stop_naming_what_to_check(buses) -> None:
    rig, _ = buses
    ks = KernelSync(rig, 0x080, 240, _timing())
    with pytest.raises(HardwareFault, match=r"^kernel SYNC not received for 0\.05 s: is the interface a SocketCAN one"):
        ks.wait(0, Sample(), lambda m: None)
    with pytest.raises(HardwareFault, match=r"^kernel SYNC not received for 20 periods"):
        ks.wait(1, Sample(), lambda m: None)
