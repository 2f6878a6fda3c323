"""Driver for the CANopen optical encoder node: decodes its PDO, EMCY and heartbeat frames."""
from __future__ import annotations

import math
from dataclasses import dataclass

from rig.drivers.profiles.rig_nodes.node import NodeMonitor
from rig.drivers.profiles.rig_nodes.protocol import ENC_FAULT, ENC_INVALID, CanLayout


@dataclass
class EncoderReading:
    counts: int
    angle: float          # rad
    sync_counter: int
    status: int
    timestamp: float      # bus timestamp of the frame, s

    @property
    def valid(self) -> bool:
        return not (self.status & (ENC_FAULT | ENC_INVALID))


class EncoderDriver(NodeMonitor):
    """State of the encoder as seen from its frames. No control, no bus ownership.

    ``handle_position`` is on the 1 kHz path, so it updates one preallocated reading in place
    instead of building objects.
    """

    def __init__(self, layout: CanLayout) -> None:
        self.layout = layout
        self._pos = layout.encoder_position
        super().__init__(layout.encoder_heartbeat, layout.encoder_emcy)
        self.rad_per_count = 2.0 * math.pi / layout.counts_per_rev
        self.reading = EncoderReading(0, 0.0, 0, 0, 0.0)

    @property
    def position_id(self) -> int:
        return self._pos.cob_id

    def handle_position(self, data: bytes | bytearray, timestamp: float) -> EncoderReading | None:
        if len(data) != self._pos.dlc:
            self.malformed += 1
            return None
        counts, counter, status = self._pos.unpack(data)
        r = self.reading
        r.counts, r.angle, r.sync_counter, r.status, r.timestamp = (
            counts, counts * self.rad_per_count, counter, status, timestamp)
        self.frames += 1
        return r
