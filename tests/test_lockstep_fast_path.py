"""The lockstep fast path (wire routes, inline device/profile/law steps, record memoryviews)
changes no bit of a run: a session written before it, with injected faults, reruns identically."""
from __future__ import annotations

import shutil
from pathlib import Path

from rig.cli import main
from rig.drivers.inproc import InProcessWire

DATA = Path(__file__).resolve().parent / "data"
# kalman, 1 s lockstep at commit f99f4b4 with sim.yaml faults: seed 7, 2 % rx/tx drops, 2 % mixed
# corruption (dlc, payload, unknown id) and an amplifier fault at 0.8 s that stops the run at tick 801.
# Recorded again (stop 20) at f99f4b4 with only the kalman design replaced by today's plain-float
# one: the first recording's LAPACK design had bits of its machine's OpenBLAS kernels, and reran
# DIFFERENT on a CPU that picks other kernels (tests/test_estimators.py checks the design's bits)
FAULTS = "old_session_f99f4b4_kalman_faults.mcap"


def test_a_fault_injection_session_from_before_the_fast_path_reruns_identically(tmp_path, capsys) -> None:
    path = tmp_path / FAULTS
    shutil.copy(DATA / FAULTS, path)
    code = main(["replay", str(path), "--rerun"])
    out = capsys.readouterr()
    assert code == 0, out.out + out.err
    assert f"rerun of {path}: identical — 801 ticks" in out.out


def test_wire_routes_follow_filter_changes_and_new_ends() -> None:
    """The per-(sender, id) route table is rebuilt when an end's filters change or an end joins."""
    import can
    wire = InProcessWire("routes", closed=True)
    a = wire.bus()
    b = wire.bus(can_filters=[{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}])
    msg = can.Message(arbitration_id=0x100, is_extended_id=False, data=b"\x01")
    a.send(msg)
    assert b.recv(0.0).data == bytearray(b"\x01")
    b.set_filters([{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}])
    a.send(msg)
    assert b.recv(0.0) is None                        # the old route would still have delivered it
    c = wire.bus()
    a.send(msg)
    got = c.recv(0.0)
    assert got is not None and got is not msg and got.is_rx   # a receiver-owned copy
    ext = can.Message(arbitration_id=0x100, is_extended_id=True, data=b"\x02")
    b.set_filters([{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}])
    a.send(ext)
    assert b.recv(0.0) is None and c.recv(0.0).is_extended_id   # same number, other kind: own route


def test_deliver_many_is_the_ports_sends_one_by_one() -> None:
    """A SYNC's answers in one wire call reach the ends as the port's send of each would: the same
    frames in the same order, each end its own copy, counted per frame, filters applied."""
    import can

    frames = [can.Message(arbitration_id=i, is_extended_id=False, data=bytes([n, 2 * n]))
              for n, i in enumerate((0x181, 0x1F0, 0x281), 1)]
    got = []
    for many in (False, True):
        wire = InProcessWire("burst", closed=True)
        send = wire.attach(lambda msg: None)
        end = wire.bus(can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in (0x181, 0x281)])
        if many:
            wire.deliver_many(frames)
        else:
            for m in frames:
                send(m)
        out = []
        while (m := end.recv(0.0)) is not None:
            out.append(m)
        assert all(m is not f for m in out for f in frames) and all(m.is_rx for m in out)
        got.append(([(m.arbitration_id, bytes(m.data)) for m in out], wire.frames))
    assert got[0] == got[1] == ([(0x181, bytes([1, 2])), (0x281, bytes([3, 6]))], 3)
