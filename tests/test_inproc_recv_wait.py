"""InProcessBus.recv_never_waits: what a caller that must let time pass asks the bus (the cia402
profile's bring-up waits), instead of reading the wire's internals."""
from __future__ import annotations

import can

from rig.drivers.inproc import InProcessWire


def test_a_closed_wire_says_recv_never_waits_and_recv_returns_at_once() -> None:
    wire = InProcessWire("closed", closed=True)
    bus = wire.bus()
    assert bus.recv_never_waits
    assert bus.recv(3600.0) is None                  # an hour's timeout: returns at once, nothing can come
    wire.bus().send(can.Message(arbitration_id=0x100, is_extended_id=False, data=b"\x01"))
    assert bus.recv(3600.0).data == bytearray(b"\x01")


def test_an_open_wire_lets_recv_wait() -> None:
    assert not InProcessWire("open").bus().recv_never_waits
