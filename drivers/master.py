"""The CANopen master's own frames: SYNC, NMT commands and the master heartbeat."""
from __future__ import annotations

import can

from .protocol import CanLayout


class Master:
    """Produces the master-side frames with reused messages (SYNC goes out at 1 kHz)."""

    def __init__(self, layout: CanLayout, bus: can.BusABC) -> None:
        self.layout = layout
        self.bus = bus
        self.overflow = layout.spec.sync_counter_overflow
        self.counter = 0
        self._sync = can.Message(arbitration_id=layout.sync.cob_id, is_extended_id=False, data=bytearray(1))
        self._hb = can.Message(arbitration_id=layout.master_heartbeat.cob_id, is_extended_id=False,
                               data=bytearray(1))
        self._nmt_id = layout.nmt.cob_id

    def next_counter(self) -> int:
        return self.counter % self.overflow + 1

    def sync(self) -> int:
        """Send SYNC with the next counter (1..overflow); returns that counter."""
        self.counter = self.counter % self.overflow + 1
        self._sync.data[0] = self.counter
        self.bus.send(self._sync)
        return self.counter

    def heartbeat(self, state: int) -> None:
        self._hb.data[0] = state
        self.bus.send(self._hb)

    def nmt(self, command: int, node: int = 0) -> None:
        self.bus.send(can.Message(arbitration_id=self._nmt_id, is_extended_id=False,
                                  data=self.layout.nmt.pack(command, node)))
