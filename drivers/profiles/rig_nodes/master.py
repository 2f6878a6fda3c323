"""The CANopen master's own frames: SYNC, NMT commands and the master heartbeat."""
from __future__ import annotations

import can

from rig.drivers.profiles.rig_nodes.protocol import CanLayout
from rig.drivers.system import WallHeartbeat


class Master:
    """Produces the master-side frames with reused messages (SYNC goes out at 1 kHz)."""

    def __init__(self, layout: CanLayout, bus: can.BusABC) -> None:
        self.layout = layout
        self.bus = bus
        self.overflow = layout.spec.sync_counter_overflow
        self.counter = 0
        #: the reused SYNC message: the profile sets its counter byte (data[0]) and sends it inline
        #: on the 1 kHz path, one call fewer per tick than a method would cost
        self.sync_frame = can.Message(arbitration_id=layout.sync.cob_id, is_extended_id=False, data=bytearray(1))
        self._hb = can.Message(arbitration_id=layout.master_heartbeat.cob_id, is_extended_id=False,
                               data=bytearray(1))
        self._nmt_id = layout.nmt.cob_id
        #: on an external bus, the heartbeat the bus sends itself on wall time (the profile starts it)
        self.wall = WallHeartbeat(bus, layout.master_heartbeat.cob_id, layout.spec.heartbeat_period_ms / 1000.0)

    def heartbeat(self, state: int) -> None:
        self._hb.data[0] = state
        self.bus.send(self._hb)

    def nmt(self, command: int, node: int = 0) -> None:
        self.bus.send(can.Message(arbitration_id=self._nmt_id, is_extended_id=False,
                                  data=self.layout.nmt.pack(command, node)))
